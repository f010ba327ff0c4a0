<?xml version="1.0" encoding="utf-8"?>
<!-- The paper's maze (Goncalves et al., Fig. 1 and 3): a 2.0 x 1.6 m arena of blocks with a
     T-shaped island in the middle and three blocks jutting from the outer walls, only 90-degree
     corners. Corridors are 0.50 m wide at their narrowest; the closed route around the island
     keeps 0.20 m or more from every wall (robot body radius 0.09 m, IR minimum range 0.07 m).
     Format: docs/worlds.md. -->
<scene name="paper_maze">
  <defines>
    <const name="W" value="2.0"/>      <!-- arena inner width [m] -->
    <const name="H" value="1.6"/>      <!-- arena inner depth [m] -->
    <const name="t" value="0.05"/>     <!-- outer wall thickness [m] -->
    <const name="h" value="0.15"/>     <!-- wall height [m] -->
    <const name="lane" value="0.3"/>   <!-- route distance from the outer walls [m] -->
  </defines>
  <obstacles>
    <!-- outer walls: their inner faces are x = 0, x = W, y = 0, y = H -->
    <cuboid><ID value="south"/><size x="W + 2*t" y="t" z="h"/><pos x="W/2" y="-t/2" z="h/2"/>
      <color_rgb r="128" g="128" b="128"/><imovable/></cuboid>
    <cuboid><ID value="north"/><size x="W + 2*t" y="t" z="h"/><pos x="W/2" y="H + t/2" z="h/2"/>
      <color_rgb r="128" g="128" b="128"/><imovable/></cuboid>
    <cuboid><ID value="west"/><size x="t" y="H" z="h"/><pos x="-t/2" y="H/2" z="h/2"/>
      <color_rgb r="128" g="128" b="128"/><imovable/></cuboid>
    <cuboid><ID value="east"/><size x="H" y="t" z="h"/><pos x="W + t/2" y="H/2" z="h/2"/>
      <rot_deg x="0" y="0" z="90"/>  <!-- a north-south wall given as a rotated block -->
      <color_rgb r="128" g="128" b="128"/><imovable/></cuboid>
    <!-- the island: a 0.8 x 0.4 m block with a tab below it (a T) -->
    <cuboid><ID value="island"/><size x="0.8" y="0.4" z="h"/><pos x="W/2" y="0.8" z="h/2"/>
      <color_rgb r="160" g="82" b="45"/></cuboid>
    <cuboid><ID value="island_tab"/><size x="0.2" y="0.1" z="h"/><pos x="W/2" y="0.55" z="h/2"/>
      <color_rgb r="160" g="82" b="45"/></cuboid>
    <!-- blocks jutting 0.1 m out of the walls, 0.2 m long -->
    <cuboid><ID value="north_jut"/><size x="0.2" y="0.1" z="h"/><pos x="0.5" y="H - 0.05" z="h/2"/>
      <color_rgb r="128" g="128" b="128"/></cuboid>
    <cuboid><ID value="east_jut"/><size x="0.1" y="0.2" z="h"/><pos x="W - 0.05" y="0.8" z="h/2"/>
      <color_rgb r="128" g="128" b="128"/></cuboid>
    <cuboid><ID value="west_jut"/><size x="0.1" y="0.2" z="h"/><pos x="0.05" y="0.8" z="h/2"/>
      <color_rgb r="128" g="128" b="128"/></cuboid>
  </obstacles>
  <robot file="robots/omni3.xml">
    <pos x="lane" y="lane"/>
    <rot_deg z="0"/>
  </robot>
  <!-- the closed route of Fig. 3: counter-clockwise around the island, back to the start -->
  <route>
    <waypoint x="W - lane" y="lane"/>
    <waypoint x="W - lane" y="H - lane"/>
    <waypoint x="lane" y="H - lane"/>
    <waypoint x="lane" y="lane"/>
  </route>
</scene>
