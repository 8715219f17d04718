<?xml version="1.0" encoding="UTF-8"?>
<!-- Dense traffic on the straight 3-lane highway: about 1,300 vehicles/h/lane, a fifth trucks. -->
<routes>
    <vType id="car" vClass="passenger" length="4.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1.0,0.1,0.8,1.2)" probability="0.65"/>
    <vType id="slow_car" vClass="passenger" length="4.5" accel="2.0" decel="4.5" sigma="0.5"
           speedFactor="normc(0.8,0.05,0.7,0.9)" probability="0.15"/>
    <vType id="truck" vClass="truck" length="12.0" accel="1.0" decel="4.0" sigma="0.5"
           maxSpeed="23.0" speedFactor="normc(1.0,0.05,0.9,1.1)" probability="0.2"/>
    <vTypeDistribution id="mix" vTypes="car slow_car truck"/>
    <route id="main" edges="highway"/>
    <!-- The road starts full (random free positions), so a short warm-up is enough. -->
    <flow id="prefill" type="mix" route="main" begin="0" end="1" number="70"
          departPos="random_free" departLane="random" departSpeed="desired"/>
    <flow id="traffic" type="mix" route="main" begin="0" end="7200" period="exp(0.85)"
          departLane="random" departSpeed="desired"/>
</routes>
