<?xml version="1.0" encoding="UTF-8"?>
<!-- tests/test_road_rules.py: a lane change inside a junction. The ego crosses a wide junction j
     (a side street each way) from a one-lane road onto a two-lane one whose left lane is for
     the left turn at k only; its route goes straight on at k. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="200" y="0" type="priority" radius="16"/>
    <node id="n" x="200" y="150"/>
    <node id="s" x="200" y="-150"/>
    <node id="k" x="320" y="0" type="priority"/>
    <node id="l" x="320" y="150"/>
    <node id="b" x="500" y="0"/>
</nodes>
