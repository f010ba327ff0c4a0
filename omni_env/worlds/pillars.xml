<?xml version="1.0" encoding="utf-8"?>
<!-- A 2.4 x 2.0 m room with six square pillars (0.16 m) in two rows; the route snakes through
     the three lanes, keeping at least 0.22 m from the pillars and the walls. -->
<scene name="pillars">
  <defines>
    <const name="W" value="2.4"/>   <!-- inner width [m] -->
    <const name="H" value="2.0"/>   <!-- inner depth [m] -->
    <const name="t" value="0.05"/>  <!-- wall thickness [m] -->
    <const name="p" value="0.16"/>  <!-- pillar side [m] -->
    <const name="y1" value="0.65"/> <!-- lower pillar row [m] -->
    <const name="y2" value="1.35"/> <!-- upper pillar row [m] -->
  </defines>
  <obstacles>
    <cuboid><size x="W + 2*t" y="t" z="0.15"/><pos x="W/2" y="-t/2" z="0.075"/></cuboid>
    <cuboid><size x="W + 2*t" y="t" z="0.15"/><pos x="W/2" y="H + t/2" z="0.075"/></cuboid>
    <cuboid><size x="t" y="H" z="0.15"/><pos x="-t/2" y="H/2" z="0.075"/></cuboid>
    <cuboid><size x="t" y="H" z="0.15"/><pos x="W + t/2" y="H/2" z="0.075"/></cuboid>
    <cuboid><ID value="p1"/><size x="p" y="p" z="0.3"/><pos x="0.6" y="y1"/></cuboid>
    <cuboid><ID value="p2"/><size x="p" y="p" z="0.3"/><pos x="1.2" y="y1"/></cuboid>
    <cuboid><ID value="p3"/><size x="p" y="p" z="0.3"/><pos x="1.8" y="y1"/></cuboid>
    <cuboid><ID value="p4"/><size x="p" y="p" z="0.3"/><pos x="0.6" y="y2"/></cuboid>
    <cuboid><ID value="p5"/><size x="p" y="p" z="0.3"/><pos x="1.2" y="y2"/></cuboid>
    <cuboid><ID value="p6"/><size x="p" y="p" z="0.3"/><pos x="1.8" y="y2"/></cuboid>
  </obstacles>
  <robot file="robots/omni3.xml">
    <pos x="0.3" y="0.3"/>
    <rot_deg z="0"/>
  </robot>
  <route>
    <waypoint x="2.1" y="0.3"/>
    <waypoint x="2.1" y="(y1 + y2)/2"/>
    <waypoint x="0.3" y="(y1 + y2)/2"/>
    <waypoint x="0.3" y="H - 0.3"/>
    <waypoint x="2.1" y="H - 0.3"/>
  </route>
</scene>
