<?xml version="1.0" encoding="UTF-8"?>
<!-- Demand as flows between the ends of the streets; SUMO routes each vehicle when it departs.
     About 360 vehicles/h eastbound and 250 westbound on the arterial, 150 vehicles/h on each side street. -->
<routes>
    <vType id="car" vClass="passenger" length="4.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1.0,0.1,0.8,1.2)"/>
    <flow id="eastbound" type="car" from="west_j1" to="j3_east" begin="0" end="7200"
          period="exp(0.10)" departLane="random" departSpeed="desired"/>
    <flow id="westbound" type="car" from="east_j3" to="j1_west" begin="0" end="7200"
          period="exp(0.07)" departLane="random" departSpeed="desired"/>
    <flow id="east_left" type="car" from="west_j1" to="j3_n3" begin="0" end="7200"
          period="exp(0.03)" departLane="random" departSpeed="desired"/>
    <flow id="n1_s1" type="car" from="n1_j1" to="j1_s1" begin="0" end="7200" period="exp(0.04)"/>
    <flow id="s1_n1" type="car" from="s1_j1" to="j1_n1" begin="0" end="7200" period="exp(0.04)"/>
    <flow id="n2_s2" type="car" from="n2_j2" to="j2_s2" begin="0" end="7200" period="exp(0.04)"/>
    <flow id="s2_n2" type="car" from="s2_j2" to="j2_n2" begin="0" end="7200" period="exp(0.04)"/>
    <flow id="n3_s3" type="car" from="n3_j3" to="j3_s3" begin="0" end="7200" period="exp(0.04)"/>
    <flow id="s3_n3" type="car" from="s3_j3" to="j3_n3" begin="0" end="7200" period="exp(0.04)"/>
    <flow id="s2_west" type="car" from="s2_j2" to="j1_west" begin="0" end="7200" period="exp(0.02)"/>
</routes>
