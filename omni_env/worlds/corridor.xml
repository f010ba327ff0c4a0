<?xml version="1.0" encoding="utf-8"?>
<!-- A winding corridor: a 2.0 x 1.5 m box split by two fins into an S-shaped path with four
     90-degree turns; at least 0.5 m wide everywhere. Only a goal: the route is planned. -->
<scene name="corridor">
  <defines>
    <const name="W" value="2.0"/>    <!-- inner width [m] -->
    <const name="H" value="1.5"/>    <!-- inner depth [m] -->
    <const name="t" value="0.05"/>   <!-- wall thickness [m] -->
    <const name="gap" value="0.5"/>  <!-- opening at the end of each fin [m] -->
  </defines>
  <obstacles>
    <cuboid><size x="W + 2*t" y="t" z="0.15"/><pos x="W/2" y="-t/2" z="0.075"/></cuboid>
    <cuboid><size x="W + 2*t" y="t" z="0.15"/><pos x="W/2" y="H + t/2" z="0.075"/></cuboid>
    <cuboid><size x="t" y="H" z="0.15"/><pos x="-t/2" y="H/2" z="0.075"/></cuboid>
    <cuboid><size x="t" y="H" z="0.15"/><pos x="W + t/2" y="H/2" z="0.075"/></cuboid>
    <!-- fin rising from the south wall, open at the top -->
    <cuboid><size x="t" y="H - gap" z="0.15"/><pos x="0.65" y="(H - gap)/2" z="0.075"/></cuboid>
    <!-- fin hanging from the north wall, open at the bottom -->
    <cuboid><size x="t" y="H - gap" z="0.15"/><pos x="1.35" y="H - (H - gap)/2" z="0.075"/>
    </cuboid>
  </obstacles>
  <robot file="robots/omni3.xml">
    <pos x="0.3" y="0.3"/>
    <rot_deg z="90"/>
  </robot>
  <goal x="1.7" y="1.2"/>
</scene>
