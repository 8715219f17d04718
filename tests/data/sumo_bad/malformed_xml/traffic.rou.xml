<routes>
    <route id="main" edges="ab bc"/>
    <flow id="f" route="main" begin="0" end="60" vehsPerHour="600"
</routes>
