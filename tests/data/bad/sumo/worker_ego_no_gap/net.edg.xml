<edges>
    <edge id="ab" from="a" to="b" numLanes="1" speed="27.8"/>
    <edge id="bc" from="b" to="c" numLanes="1" speed="27.8"/>
</edges>
