<?xml version="1.0" encoding="UTF-8"?>
<!-- One signalised crossing 300 m down a straight road, with a side street. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="300" y="0" type="traffic_light"/>
    <node id="b" x="450" y="0"/>
    <node id="n" x="300" y="100"/>
    <node id="s" x="300" y="-100"/>
</nodes>
