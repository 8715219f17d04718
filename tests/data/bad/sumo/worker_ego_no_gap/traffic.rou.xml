<routes>
    <route id="main" edges="ab bc"/>
    <!-- parked where the ego enters, for longer than the ego waits for a gap: every file is
         valid and sumo runs it without error, so only the worker's reset can find the problem -->
    <vehicle id="blocker" route="main" depart="0" departPos="0" departSpeed="0">
        <stop lane="ab_0" startPos="0" endPos="8" duration="100000"/>
    </vehicle>
</routes>
