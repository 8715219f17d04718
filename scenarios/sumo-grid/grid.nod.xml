<?xml version="1.0" encoding="UTF-8"?>
<!-- A 4x4 grid of signalised junctions 200 m apart (cN_M: column N, row M) and the fringe
     nodes 150 m outside it where the streets enter (w/e/s/n + index). -->
<nodes>
    <node id="c0_0" x="0" y="0" type="traffic_light"/>
    <node id="c0_1" x="0" y="200" type="traffic_light"/>
    <node id="c0_2" x="0" y="400" type="traffic_light"/>
    <node id="c0_3" x="0" y="600" type="traffic_light"/>
    <node id="c1_0" x="200" y="0" type="traffic_light"/>
    <node id="c1_1" x="200" y="200" type="traffic_light"/>
    <node id="c1_2" x="200" y="400" type="traffic_light"/>
    <node id="c1_3" x="200" y="600" type="traffic_light"/>
    <node id="c2_0" x="400" y="0" type="traffic_light"/>
    <node id="c2_1" x="400" y="200" type="traffic_light"/>
    <node id="c2_2" x="400" y="400" type="traffic_light"/>
    <node id="c2_3" x="400" y="600" type="traffic_light"/>
    <node id="c3_0" x="600" y="0" type="traffic_light"/>
    <node id="c3_1" x="600" y="200" type="traffic_light"/>
    <node id="c3_2" x="600" y="400" type="traffic_light"/>
    <node id="c3_3" x="600" y="600" type="traffic_light"/>
    <node id="w0" x="-150" y="0" type="priority"/>
    <node id="e0" x="750" y="0" type="priority"/>
    <node id="s0" x="0" y="-150" type="priority"/>
    <node id="n0" x="0" y="750" type="priority"/>
    <node id="w1" x="-150" y="200" type="priority"/>
    <node id="e1" x="750" y="200" type="priority"/>
    <node id="s1" x="200" y="-150" type="priority"/>
    <node id="n1" x="200" y="750" type="priority"/>
    <node id="w2" x="-150" y="400" type="priority"/>
    <node id="e2" x="750" y="400" type="priority"/>
    <node id="s2" x="400" y="-150" type="priority"/>
    <node id="n2" x="400" y="750" type="priority"/>
    <node id="w3" x="-150" y="600" type="priority"/>
    <node id="e3" x="750" y="600" type="priority"/>
    <node id="s3" x="600" y="-150" type="priority"/>
    <node id="n3" x="600" y="750" type="priority"/>
</nodes>
