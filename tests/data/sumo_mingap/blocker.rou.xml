<!-- A vehicle standing still 30 m down the right lane (SUMO's default minGap: 2.5 m). -->
<routes>
    <route id="road" edges="road"/>
    <vehicle id="blocker" route="road" depart="0" departLane="0" departPos="30" departSpeed="0">
        <stop lane="road_0" endPos="35" duration="100000"/>
    </vehicle>
</routes>
