<?xml version="1.0"?>
<!DOCTYPE routes [
  <!ENTITY secret SYSTEM "file:///etc/passwd">
]>
<routes>
    <route id="main" edges="ab bc"/>
    <vType id="t" color="&secret;"/>
</routes>
