<?xml version="1.0" encoding="UTF-8"?>
<!-- Explicit connections: the acceleration lane (SUMO lane 0) has none onto main_out. -->
<connections>
    <connection from="ramp" to="acceleration" fromLane="0" toLane="0"/>
    <connection from="main_in" to="acceleration" fromLane="0" toLane="1"/>
    <connection from="main_in" to="acceleration" fromLane="1" toLane="2"/>
    <connection from="acceleration" to="main_out" fromLane="1" toLane="0"/>
    <connection from="acceleration" to="main_out" fromLane="2" toLane="1"/>
</connections>
