<?xml version="1.0" encoding="UTF-8"?>
<!-- A 4-lane road whose route turns right at j: only the rightmost lane connects to the turn. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="200" y="0" type="priority"/>
    <node id="b" x="400" y="0"/>
    <node id="r" x="200" y="-200"/>
</nodes>
