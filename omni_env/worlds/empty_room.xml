<?xml version="1.0" encoding="utf-8"?>
<!-- An empty 2.0 x 2.0 m room: four walls, a square route 0.5 m in from them. -->
<scene name="empty_room">
  <defines>
    <const name="L" value="2.0"/>   <!-- inner side [m] -->
    <const name="t" value="0.05"/>  <!-- wall thickness [m] -->
  </defines>
  <obstacles>
    <cuboid><size x="L + 2*t" y="t" z="0.15"/><pos x="L/2" y="-t/2" z="0.075"/></cuboid>
    <cuboid><size x="L + 2*t" y="t" z="0.15"/><pos x="L/2" y="L + t/2" z="0.075"/></cuboid>
    <cuboid><size x="t" y="L" z="0.15"/><pos x="-t/2" y="L/2" z="0.075"/></cuboid>
    <cuboid><size x="t" y="L" z="0.15"/><pos x="L + t/2" y="L/2" z="0.075"/></cuboid>
  </obstacles>
  <robot file="robots/omni3.xml">
    <pos x="0.5" y="0.5"/>
    <rot_deg z="0"/>
  </robot>
  <route>
    <waypoint x="L - 0.5" y="0.5"/>
    <waypoint x="L - 0.5" y="L - 0.5"/>
    <waypoint x="0.5" y="L - 0.5"/>
    <waypoint x="0.5" y="0.5"/>
  </route>
</scene>
