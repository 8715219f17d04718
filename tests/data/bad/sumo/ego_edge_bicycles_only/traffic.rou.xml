<routes>
    <route id="main" edges="ab bc"/>
</routes>
