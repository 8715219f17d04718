<?xml version="1.0" encoding="UTF-8"?>
<!-- The arterial: 2 lanes each way at 50 km/h; side streets: 1 lane each way at 40 km/h. -->
<edges>
    <edge id="west_j1" from="west" to="j1" numLanes="2" speed="13.89"/>
    <edge id="j1_west" from="j1" to="west" numLanes="2" speed="13.89"/>
    <edge id="j1_j2" from="j1" to="j2" numLanes="2" speed="13.89"/>
    <edge id="j2_j1" from="j2" to="j1" numLanes="2" speed="13.89"/>
    <edge id="j2_j3" from="j2" to="j3" numLanes="2" speed="13.89"/>
    <edge id="j3_j2" from="j3" to="j2" numLanes="2" speed="13.89"/>
    <edge id="j3_east" from="j3" to="east" numLanes="2" speed="13.89"/>
    <edge id="east_j3" from="east" to="j3" numLanes="2" speed="13.89"/>
    <edge id="n1_j1" from="n1" to="j1" numLanes="1" speed="11.11"/>
    <edge id="j1_n1" from="j1" to="n1" numLanes="1" speed="11.11"/>
    <edge id="s1_j1" from="s1" to="j1" numLanes="1" speed="11.11"/>
    <edge id="j1_s1" from="j1" to="s1" numLanes="1" speed="11.11"/>
    <edge id="n2_j2" from="n2" to="j2" numLanes="1" speed="11.11"/>
    <edge id="j2_n2" from="j2" to="n2" numLanes="1" speed="11.11"/>
    <edge id="s2_j2" from="s2" to="j2" numLanes="1" speed="11.11"/>
    <edge id="j2_s2" from="j2" to="s2" numLanes="1" speed="11.11"/>
    <edge id="n3_j3" from="n3" to="j3" numLanes="1" speed="11.11"/>
    <edge id="j3_n3" from="j3" to="n3" numLanes="1" speed="11.11"/>
    <edge id="s3_j3" from="s3" to="j3" numLanes="1" speed="11.11"/>
    <edge id="j3_s3" from="j3" to="s3" numLanes="1" speed="11.11"/>
</edges>
