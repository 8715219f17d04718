<?xml version="1.0" encoding="UTF-8"?>
<!-- Motorway traffic (~1,100 vehicles/h/lane) and ramp traffic (~450 vehicles/h). -->
<routes>
    <vType id="car" vClass="passenger" length="4.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1.0,0.1,0.8,1.2)" probability="0.8"/>
    <vType id="truck" vClass="truck" length="12.0" accel="1.0" decel="4.0" sigma="0.5"
           maxSpeed="23.0" probability="0.2"/>
    <vTypeDistribution id="mix" vTypes="car truck"/>
    <route id="through" edges="main_in acceleration main_out"/>
    <route id="merging" edges="ramp acceleration main_out"/>
    <route id="after_merge" edges="main_out"/>
    <!-- The roads start full (random free positions), so a short warm-up is enough. -->
    <flow id="prefill_in" type="mix" route="through" begin="0" end="1" number="20"
          departPos="random_free" departLane="random" departSpeed="desired"/>
    <flow id="prefill_out" type="mix" route="after_merge" begin="0" end="1" number="35"
          departPos="random_free" departLane="random" departSpeed="desired"/>
    <flow id="motorway" type="mix" route="through" begin="0" end="7200" period="exp(0.61)"
          departLane="random" departSpeed="desired"/>
    <flow id="ramp_traffic" type="mix" route="merging" begin="0" end="7200" period="exp(0.125)"
          departLane="best" departSpeed="desired"/>
</routes>
