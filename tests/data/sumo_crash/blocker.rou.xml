<!-- A vehicle standing still 300 m down the right lane: the ego, keeping 25 m/s, runs into it. -->
<routes>
    <route id="road" edges="road"/>
    <vehicle id="blocker" route="road" depart="0" departLane="0" departPos="300" departSpeed="0">
        <stop lane="road_0" endPos="305" duration="100000"/>
    </vehicle>
</routes>
