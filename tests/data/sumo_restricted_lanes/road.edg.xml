<?xml version="1.0" encoding="UTF-8"?>
<!-- SUMO lane 0 (the rightmost) a sidewalk, 1 a bus lane, 2-4 for cars; from lane 4 (the
     leftmost) only buses may change right (a no-change marking: changeRight). -->
<edges>
    <edge id="a_b" from="a" to="b" numLanes="5" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="bus"/>
        <lane index="4" changeRight="bus"/>
    </edge>
</edges>
