<?xml version="1.0" encoding="UTF-8"?>
<!-- ~1,000 vehicles/h/lane towards a work zone that closes the right lane for 300 m. -->
<routes>
    <vType id="car" vClass="passenger" length="4.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1.0,0.1,0.8,1.2)" probability="0.8"/>
    <vType id="truck" vClass="truck" length="12.0" accel="1.0" decel="4.0" sigma="0.5"
           maxSpeed="23.0" probability="0.2"/>
    <vTypeDistribution id="mix" vTypes="car truck"/>
    <route id="through" edges="approach work_zone exit"/>
    <route id="after_zone" edges="exit"/>
    <!-- The roads start full (random free positions), so a short warm-up is enough. -->
    <flow id="prefill_approach" type="mix" route="through" begin="0" end="1" number="30"
          departPos="random_free" departLane="random" departSpeed="desired"/>
    <flow id="prefill_exit" type="mix" route="after_zone" begin="0" end="1" number="30"
          departPos="random_free" departLane="random" departSpeed="desired"/>
    <flow id="traffic" type="mix" route="through" begin="0" end="7200" period="exp(0.83)"
          departLane="random" departSpeed="desired"/>
</routes>
