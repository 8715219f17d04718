<additional>
    <!-- A program that never turns green: the ego could only wait or run it. -->
    <tlLogic id="j" type="static" programID="always_red" offset="0">
        <phase duration="60" state="rrrr"/>
    </tlLogic>
</additional>
