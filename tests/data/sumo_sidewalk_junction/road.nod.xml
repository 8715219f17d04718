<?xml version="1.0" encoding="UTF-8"?>
<!-- tests/test_road_rules.py: two roads with a sidewalk as SUMO's lane 0 and two car lanes, through
     a wide junction (radius 40 m), so that the ego takes several decisions inside it. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="200" y="0" type="priority" radius="40"/>
    <node id="b" x="400" y="0"/>
</nodes>
