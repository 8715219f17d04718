<?xml version="1.0" encoding="UTF-8"?>
<!-- Demand as flows between the fringes, routed by SUMO when each vehicle departs: straight
     through and turning, about 200 vehicles/h into each of the 16 streets that enter. -->
<routes>
    <vType id="car" vClass="passenger" length="4.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1.0,0.1,0.8,1.2)"/>
    <flow id="f0" type="car" from="w0_c0_0" to="c3_0_e0" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f0t" type="car" from="w0_c0_0" to="c0_3_n0" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f1" type="car" from="e0_c3_0" to="c0_0_w0" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f1t" type="car" from="e0_c3_0" to="c3_0_s3" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f2" type="car" from="s0_c0_0" to="c0_3_n0" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f2t" type="car" from="s0_c0_0" to="c3_0_e0" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f3" type="car" from="n0_c0_3" to="c0_0_s0" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f3t" type="car" from="n0_c0_3" to="c0_3_w3" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f4" type="car" from="w1_c0_1" to="c3_1_e1" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f4t" type="car" from="w1_c0_1" to="c1_3_n1" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f5" type="car" from="e1_c3_1" to="c0_1_w1" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f5t" type="car" from="e1_c3_1" to="c2_0_s2" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f6" type="car" from="s1_c1_0" to="c1_3_n1" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f6t" type="car" from="s1_c1_0" to="c3_1_e1" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f7" type="car" from="n1_c1_3" to="c1_0_s1" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f7t" type="car" from="n1_c1_3" to="c0_2_w2" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f8" type="car" from="w2_c0_2" to="c3_2_e2" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f8t" type="car" from="w2_c0_2" to="c2_3_n2" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f9" type="car" from="e2_c3_2" to="c0_2_w2" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f9t" type="car" from="e2_c3_2" to="c1_0_s1" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f10" type="car" from="s2_c2_0" to="c2_3_n2" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f10t" type="car" from="s2_c2_0" to="c3_2_e2" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f11" type="car" from="n2_c2_3" to="c2_0_s2" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f11t" type="car" from="n2_c2_3" to="c0_1_w1" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f12" type="car" from="w3_c0_3" to="c3_3_e3" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f12t" type="car" from="w3_c0_3" to="c3_3_n3" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f13" type="car" from="e3_c3_3" to="c0_3_w3" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f13t" type="car" from="e3_c3_3" to="c0_0_s0" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f14" type="car" from="s3_c3_0" to="c3_3_n3" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f14t" type="car" from="s3_c3_0" to="c3_3_e3" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
    <flow id="f15" type="car" from="n3_c3_3" to="c3_0_s3" begin="0" end="7200" period="exp(0.04)" departLane="random" departSpeed="desired"/>
    <flow id="f15t" type="car" from="n3_c3_3" to="c0_0_w0" begin="0" end="7200" period="exp(0.015)" departLane="random" departSpeed="desired"/>
</routes>
