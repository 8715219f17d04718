<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <route id="cross" edges="n_j j_s"/>
</routes>
