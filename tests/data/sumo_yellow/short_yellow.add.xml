<?xml version="1.0" encoding="UTF-8"?>
<!-- netconvert's program for j with a 2 s yellow: shorter than a car at 14 m/s that can no longer
     stop comfortably may need to reach the stop line (up to 30 m at 3.5 m/s^2: 2.1 s). -->
<additional>
    <tlLogic id="j" type="static" programID="short" offset="0">
        <phase duration="42" state="rrGG"/>
        <phase duration="2" state="rryy"/>
        <phase duration="42" state="GGrr"/>
        <phase duration="2" state="yyrr"/>
    </tlLogic>
</additional>
