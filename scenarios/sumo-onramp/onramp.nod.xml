<?xml version="1.0" encoding="UTF-8"?>
<!-- A 2-lane motorway with an on-ramp: the ramp becomes a 300 m acceleration lane that ends. -->
<nodes>
    <node id="west" x="0" y="0"/>
    <node id="ramp_start" x="150" y="-140"/>
    <node id="merge" x="600" y="0"/>
    <node id="lane_end" x="900" y="0"/>
    <node id="east" x="1850" y="220"/>
</nodes>
