<?xml version="1.0" encoding="UTF-8"?>
<!-- A program in which the ego's approach (links 2, 3: a_j) stays red over three phases: the side
     street's green, its yellow and an all-red. From the first, the program's next switch (to the
     side street's yellow) leads to red again; the ego's green comes 3 + 2 s after it. -->
<additional>
    <tlLogic id="j" type="static" programID="red_twice" offset="0">
        <phase duration="20" state="GGrr"/>
        <phase duration="3" state="yyrr"/>
        <phase duration="2" state="rrrr"/>
        <phase duration="20" state="rrGG"/>
        <phase duration="3" state="rryy"/>
    </tlLogic>
</additional>
