<?xml version="1.0" encoding="UTF-8"?>
<!-- One slow car ahead of the ego, turning left as the ego's route does. -->
<routes>
    <vType id="slow" maxSpeed="8.0"/>
    <vehicle id="turner" type="slow" depart="0" departPos="60" departSpeed="8.0">
        <route edges="a_j j_n"/>
    </vehicle>
</routes>
