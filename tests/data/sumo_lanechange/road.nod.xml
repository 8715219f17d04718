<?xml version="1.0" encoding="UTF-8"?>
<!-- tests/test_safety.py: a straight two-lane road, 600 m, for lane changes into short gaps. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="b" x="600" y="0"/>
</nodes>
