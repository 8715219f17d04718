<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T13:12:14.140972+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="net.nod.xml"/>
        <edge-files value="net.edg.xml"/>
    </input>

    <output>
        <output-file value="net.net.xml"/>
    </output>

    <report>
        <no-warnings value="true"/>
    </report>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,1000.00,200.00" origBoundary="0.00,0.00,1000.00,200.00" projParameter="!"/>

    <edge id=":b_0" function="internal">
        <lane id=":b_0_0" index="0" speed="27.80" length="0.10" shape="500.00,-4.80 500.00,-4.80"/>
        <lane id=":b_0_1" index="1" speed="27.80" length="0.10" shape="500.00,-1.60 500.00,-1.60"/>
    </edge>

    <edge id="ab" from="a" to="b" priority="-1">
        <lane id="ab_0" index="0" speed="27.80" length="500.00" shape="0.00,-4.80 500.00,-4.80"/>
        <lane id="ab_1" index="1" speed="27.80" length="500.00" shape="0.00,-1.60 500.00,-1.60"/>
    </edge>
    <edge id="bc" from="b" to="c" priority="-1">
        <lane id="bc_0" index="0" speed="27.80" length="500.00" shape="500.00,-4.80 1000.00,-4.80"/>
        <lane id="bc_1" index="1" speed="27.80" length="500.00" shape="500.00,-1.60 1000.00,-1.60"/>
    </edge>
    <edge id="island" from="d" to="e" priority="-1">
        <lane id="island_0" index="0" speed="13.90" length="500.00" shape="0.00,198.40 500.00,198.40"/>
    </edge>

    <junction id="a" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-6.40"/>
    <junction id="b" type="priority" x="500.00" y="0.00" incLanes="ab_0 ab_1" intLanes=":b_0_0 :b_0_1" shape="500.00,0.00 500.00,-6.40 500.00,0.00">
        <request index="0" response="00" foes="00" cont="0"/>
        <request index="1" response="00" foes="00" cont="0"/>
    </junction>
    <junction id="c" type="dead_end" x="1000.00" y="0.00" incLanes="bc_0 bc_1" intLanes="" shape="1000.00,-6.40 1000.00,0.00"/>
    <junction id="d" type="dead_end" x="0.00" y="200.00" incLanes="" intLanes="" shape="0.00,200.00 0.00,196.80"/>
    <junction id="e" type="dead_end" x="500.00" y="200.00" incLanes="island_0" intLanes="" shape="500.00,196.80 500.00,200.00"/>

    <connection from="ab" to="bc" fromLane="0" toLane="0" via=":b_0_0" dir="s" state="M"/>
    <connection from="ab" to="bc" fromLane="1" toLane="1" via=":b_0_1" dir="s" state="M"/>

    <connection from=":b_0" to="bc" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":b_0" to="bc" fromLane="1" toLane="1" dir="s" state="M"/>

</net>
