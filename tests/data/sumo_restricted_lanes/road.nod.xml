<?xml version="1.0" encoding="UTF-8"?>
<!-- tests/test_road_rules.py: a straight 600 m road with lanes a car may not use (road.edg.xml). -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="b" x="600" y="0"/>
</nodes>
