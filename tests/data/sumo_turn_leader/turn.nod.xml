<?xml version="1.0" encoding="UTF-8"?>
<!-- A one-lane road that turns left at j, a priority junction with no other traffic. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="200" y="0" type="priority"/>
    <node id="b" x="400" y="0"/>
    <node id="n" x="200" y="200"/>
</nodes>
