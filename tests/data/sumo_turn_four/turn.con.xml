<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="a_j" to="j_r" fromLane="0" toLane="0"/>
    <connection from="a_j" to="j_b" fromLane="1" toLane="0"/>
    <connection from="a_j" to="j_b" fromLane="2" toLane="1"/>
    <connection from="a_j" to="j_b" fromLane="3" toLane="2"/>
</connections>
