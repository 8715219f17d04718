<!-- Demand as a real-city scenario keeps it: from 23,512 s (about 6:32 in the morning) on. -->
<routes>
    <route id="road" edges="road"/>
    <flow id="morning" route="road" begin="23512" end="27000" period="3" departLane="random"
          departSpeed="desired"/>
</routes>
