<?xml version="1.0" encoding="UTF-8"?>
<!-- tests/test_road_rules.py: two roads crossing at a signalised junction j. The test gives
     both roads' links priority green ('G') at once, as a cluster junction's program may give two
     links whose internal lanes overlap: SUMO's right of way then lets both go. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="200" y="0" type="traffic_light"/>
    <node id="b" x="400" y="0"/>
    <node id="n" x="200" y="200"/>
    <node id="s" x="200" y="-200"/>
</nodes>
