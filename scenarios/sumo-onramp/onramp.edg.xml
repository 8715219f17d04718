<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="main_in" from="west" to="merge" numLanes="2" speed="27.8"/>
    <edge id="ramp" from="ramp_start" to="merge" numLanes="1" speed="22.2"
          shape="150,-140 350,-60 600,-5 600,0"/>
    <edge id="acceleration" from="merge" to="lane_end" numLanes="3" speed="27.8"/>
    <!-- a gentle left curve after the merge -->
    <edge id="main_out" from="lane_end" to="east" numLanes="2" speed="27.8"
          shape="900,0 1300,20 1600,90 1850,220"/>
</edges>
