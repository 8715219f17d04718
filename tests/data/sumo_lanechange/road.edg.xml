<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="a_b" from="a" to="b" numLanes="2" speed="16.67"/>
</edges>
