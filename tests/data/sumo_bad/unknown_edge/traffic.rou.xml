<routes>
    <route id="main" edges="ab bc"/>
    <route id="detour" edges="ab nowhere"/>
</routes>
