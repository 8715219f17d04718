<routes>
    <route id="main" edges="ab bc"/>
    <vehicle id="late" route="main" depart="soon"/>
</routes>
