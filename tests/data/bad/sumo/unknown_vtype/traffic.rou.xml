<routes>
    <route id="main" edges="ab bc"/>
    <vehicle id="v0" type="nope" route="main" depart="1"/>
</routes>
