<?xml version="1.0" encoding="UTF-8"?>
<!-- tests/test_safety.py: a side street. The ego's road a -> j -> b crosses the main road n -> j -> s
     at j, an unsignalised priority junction where the ego must give way. -->
<nodes>
    <node id="a" x="0" y="0"/>
    <node id="j" x="200" y="0" type="priority"/>
    <node id="b" x="400" y="0"/>
    <node id="n" x="200" y="200"/>
    <node id="s" x="200" y="-200"/>
</nodes>
