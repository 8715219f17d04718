<routes>
    <!-- Straße nach München -->
    <route id="main" edges="ab bc"/>
</routes>
