<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="a_j" from="a" to="j" numLanes="4" speed="13.89"/>
    <edge id="j_b" from="j" to="b" numLanes="3" speed="13.89"/>
    <edge id="j_r" from="j" to="r" numLanes="1" speed="13.89"/>
</edges>
