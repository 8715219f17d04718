<routes>
    <route id="main" edges="ab bc"/>
    <flow id="f" route="main" begin="0" end="3600" vehsPerHour="600" departLane="random"/>
</routes>
