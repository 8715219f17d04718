<?xml version="1.0" encoding="UTF-8"?>
<!-- A green wave eastbound: each junction's program starts 22 s after the one before (300 m at
     about 50 km/h), and the arterial gets 50 of the 90 s; j3 gives the eastbound left turn a
     protected phase. Link order as netconvert numbers them: the side streets' links first and
     third (rrrr...), the arterial's second and fourth. -->
<additional>
    <tlLogic id="j1" type="static" programID="wave" offset="0">
        <phase duration="50" state="rrrrGGGggrrrrGGGgg"/>
        <phase duration="3"  state="rrrryyyyyrrrryyyyy"/>
        <phase duration="34" state="GGggrrrrrGGggrrrrr"/>
        <phase duration="3"  state="yyyyrrrrryyyyrrrrr"/>
    </tlLogic>
    <tlLogic id="j2" type="static" programID="wave" offset="22">
        <phase duration="50" state="rrrrGGGggrrrrGGGgg"/>
        <phase duration="3"  state="rrrryyyyyrrrryyyyy"/>
        <phase duration="34" state="GGggrrrrrGGggrrrrr"/>
        <phase duration="3"  state="yyyyrrrrryyyyrrrrr"/>
    </tlLogic>
    <!-- j3: after the arterial's shared green (the eastbound left turn gives way to oncoming
         traffic: "g"), westbound stops and the eastbound left turn gets 11 s of its own ("G"). -->
    <tlLogic id="j3" type="static" programID="wave" offset="44">
        <phase duration="36" state="rrrrGGGggrrrrGGGgg"/>
        <phase duration="3"  state="rrrryyyyyrrrrGGGgg"/>
        <phase duration="11" state="rrrrrrrrrrrrrGGGGG"/>
        <phase duration="3"  state="rrrrrrrrrrrrryyyyy"/>
        <phase duration="34" state="GGggrrrrrGGggrrrrr"/>
        <phase duration="3"  state="yyyyrrrrryyyyrrrrr"/>
    </tlLogic>
</additional>
