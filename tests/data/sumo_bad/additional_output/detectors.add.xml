<additional>
    <edgeData id="counts" period="60" file="../../../leaked-edgedata.xml"/>
</additional>
