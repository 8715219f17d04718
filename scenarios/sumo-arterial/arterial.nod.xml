<?xml version="1.0" encoding="UTF-8"?>
<!-- A 1.2 km east-west arterial with three signalised junctions, 300 m apart, and side streets. -->
<nodes>
    <node id="west" x="0" y="0" type="priority"/>
    <node id="j1" x="300" y="0" type="traffic_light"/>
    <node id="j2" x="600" y="0" type="traffic_light"/>
    <node id="j3" x="900" y="0" type="traffic_light"/>
    <node id="east" x="1200" y="0" type="priority"/>
    <node id="n1" x="300" y="200" type="priority"/>
    <node id="s1" x="300" y="-200" type="priority"/>
    <node id="n2" x="600" y="200" type="priority"/>
    <node id="s2" x="600" y="-200" type="priority"/>
    <node id="n3" x="900" y="250" type="priority"/>
    <node id="s3" x="900" y="-200" type="priority"/>
</nodes>
