<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="a_j" from="a" to="j" numLanes="1" speed="13.89"/>
    <edge id="j_b" from="j" to="b" numLanes="1" speed="13.89"/>
    <edge id="n_j" from="n" to="j" numLanes="1" speed="13.89"/>
    <edge id="j_s" from="j" to="s" numLanes="1" speed="13.89"/>
</edges>
