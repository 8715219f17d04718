<routes>
    <route id="main" edges="ab bc"/>
    <vehicle id="v0" route="main" dep
