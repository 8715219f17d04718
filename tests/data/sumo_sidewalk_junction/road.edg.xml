<?xml version="1.0" encoding="UTF-8"?>
<!-- The junction's lanes for cars are its lanes 0 and 1; they lead to lanes 1 and 2 of j_b. -->
<edges>
    <edge id="a_j" from="a" to="j" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
    </edge>
    <edge id="j_b" from="j" to="b" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
    </edge>
</edges>
