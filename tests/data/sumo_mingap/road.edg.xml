<edges>
    <edge id="road" from="start" to="end" numLanes="2" speed="27.8"/>
</edges>
