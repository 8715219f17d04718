<edges>
    <edge id="ab" from="a" to="b" numLanes="2" speed="27.8"/>
    <edge id="bc" from="b" to="c" numLanes="2" speed="27.8"/>
    <edge id="island" from="d" to="e" numLanes="1" speed="13.9"/>
</edges>
