<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="a_j" to="j_k" fromLane="0" toLane="0"/>
    <connection from="j_k" to="k_b" fromLane="0" toLane="0"/>
    <connection from="j_k" to="k_l" fromLane="1" toLane="0"/>
</connections>
