<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T13:29:45.013534+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="wz.nod.xml"/>
        <edge-files value="wz.edg.xml"/>
        <connection-files value="wz.con.xml"/>
    </input>

    <output>
        <output-file value="workzone.net.xml"/>
    </output>

    <report>
        <no-warnings value="true"/>
    </report>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,1700.00,0.00" origBoundary="0.00,0.00,1700.00,0.00" projParameter="!"/>

    <edge id=":zone_end_0" function="internal">
        <lane id=":zone_end_0_0" index="0" speed="25.00" length="8.54" shape="796.00,-4.80 798.46,-5.30 800.00,-6.40 801.54,-7.50 804.00,-8.00"/>
        <lane id=":zone_end_0_1" index="1" speed="25.00" length="8.54" shape="796.00,-1.60 798.46,-2.10 800.00,-3.20 801.54,-4.30 804.00,-4.80"/>
        <lane id=":zone_end_0_2" index="2" speed="25.00" length="8.54" shape="796.00,-1.60 804.00,-1.60"/>
    </edge>
    <edge id=":zone_start_0" function="internal">
        <lane id=":zone_start_0_0" index="0" speed="25.00" length="8.00" shape="496.00,-4.80 504.00,-4.80"/>
        <lane id=":zone_start_0_1" index="1" speed="25.00" length="8.00" shape="496.00,-1.60 504.00,-1.60"/>
    </edge>

    <edge id="approach" from="start" to="zone_start" priority="-1">
        <lane id="approach_0" index="0" speed="27.80" length="496.00" shape="0.00,-8.00 496.00,-8.00"/>
        <lane id="approach_1" index="1" speed="27.80" length="496.00" shape="0.00,-4.80 496.00,-4.80"/>
        <lane id="approach_2" index="2" speed="27.80" length="496.00" shape="0.00,-1.60 496.00,-1.60"/>
    </edge>
    <edge id="exit" from="zone_end" to="end" priority="-1">
        <lane id="exit_0" index="0" speed="27.80" length="896.00" shape="804.00,-8.00 1700.00,-8.00"/>
        <lane id="exit_1" index="1" speed="27.80" length="896.00" shape="804.00,-4.80 1700.00,-4.80"/>
        <lane id="exit_2" index="2" speed="27.80" length="896.00" shape="804.00,-1.60 1700.00,-1.60"/>
    </edge>
    <edge id="work_zone" from="zone_start" to="zone_end" priority="-1">
        <lane id="work_zone_0" index="0" speed="22.20" length="292.00" shape="504.00,-4.80 796.00,-4.80"/>
        <lane id="work_zone_1" index="1" speed="22.20" length="292.00" shape="504.00,-1.60 796.00,-1.60"/>
    </edge>

    <junction id="end" type="dead_end" x="1700.00" y="0.00" incLanes="exit_0 exit_1 exit_2" intLanes="" shape="1700.00,-9.60 1700.00,0.00"/>
    <junction id="start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-9.60"/>
    <junction id="zone_end" type="priority" x="800.00" y="0.00" incLanes="work_zone_0 work_zone_1" intLanes=":zone_end_0_0 :zone_end_0_1 :zone_end_0_2" shape="804.00,0.00 804.00,-9.60 800.97,-8.77 799.03,-7.23 797.79,-6.64 796.00,-6.40 796.00,0.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="zone_start" type="priority" x="500.00" y="0.00" incLanes="approach_0 approach_1 approach_2" intLanes=":zone_start_0_0 :zone_start_0_1" shape="504.00,0.00 504.00,-6.40 500.97,-7.23 499.03,-8.77 497.79,-9.36 496.00,-9.60 496.00,0.00">
        <request index="0" response="00" foes="00" cont="0"/>
        <request index="1" response="00" foes="00" cont="0"/>
    </junction>

    <connection from="approach" to="work_zone" fromLane="1" toLane="0" via=":zone_start_0_0" dir="s" state="M"/>
    <connection from="approach" to="work_zone" fromLane="2" toLane="1" via=":zone_start_0_1" dir="s" state="M"/>
    <connection from="work_zone" to="exit" fromLane="0" toLane="0" via=":zone_end_0_0" dir="s" state="M"/>
    <connection from="work_zone" to="exit" fromLane="1" toLane="1" via=":zone_end_0_1" dir="s" state="M"/>
    <connection from="work_zone" to="exit" fromLane="1" toLane="2" via=":zone_end_0_2" dir="s" state="M"/>

    <connection from=":zone_end_0" to="exit" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":zone_end_0" to="exit" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":zone_end_0" to="exit" fromLane="2" toLane="2" dir="s" state="M"/>
    <connection from=":zone_start_0" to="work_zone" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":zone_start_0" to="work_zone" fromLane="1" toLane="1" dir="s" state="M"/>

</net>
