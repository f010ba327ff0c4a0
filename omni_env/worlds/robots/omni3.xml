<?xml version="1.0" encoding="utf-8"?>
<!-- omni-nav's default robot: the three-wheel omni base of SimTwo's Omni3.xml (DESIGN section 4) -->
<!-- with three pairs of Sharp GP2D120 sensors facing 0, +120 and -120 degrees, Ls = 0.03 m. -->
<!-- Tags and units: docs/worlds.md. omni_env/robot.py default_robot() holds the same values. -->
<robot name="omni3">
  <wheels>
    <tyre radius="0.04" centerdist="0.09"/>
    <encoder ppr="1000"/>
    <motor tau="0.03" max_speed="1" max_accel="4" loop_dt="0.01" vmax="12" ri="0.3" ki="0.024"
           inertia="0.002"/>
    <gear ratio="12"/>
    <slip std="0.05"/>
    <wheel><axis angle_deg="-60"/></wheel>
    <wheel><axis angle_deg="60"/></wheel>
    <wheel><axis angle_deg="180"/></wheel>
  </wheels>
  <body radius="0.09"/>
  <control period="0.04"/>
  <vision latency="0.06" noise_xy="0.003" noise_theta="0.01"/>  <!-- the hardware path's camera -->
  <sensors>
    <IRSharp>
      <pos x="0.08" y="0.03"/>
      <rot_deg z="0"/>
      <noise var_k="3e-05" var_d="3e-05" offset="0.1881" gain="4.6779"/>
      <adc vref="2.56" bits="8" samples="10"/>
      <range min="0.07" max="1"/>
    </IRSharp>
    <IRSharp>
      <pos x="0.08" y="-0.03"/>
      <rot_deg z="0"/>
      <noise var_k="3e-05" var_d="3e-05" offset="0.1881" gain="4.6779"/>
      <adc vref="2.56" bits="8" samples="10"/>
      <range min="0.07" max="1"/>
    </IRSharp>
    <IRSharp>
      <pos x="-0.06598076211353314" y="0.0542820323027551"/>
      <rot_deg z="120"/>
      <noise var_k="3e-05" var_d="3e-05" offset="0.1881" gain="4.6779"/>
      <adc vref="2.56" bits="8" samples="10"/>
      <range min="0.07" max="1"/>
    </IRSharp>
    <IRSharp>
      <pos x="-0.01401923788646682" y="0.08428203230275508"/>
      <rot_deg z="120"/>
      <noise var_k="3e-05" var_d="3e-05" offset="0.1881" gain="4.6779"/>
      <adc vref="2.56" bits="8" samples="10"/>
      <range min="0.07" max="1"/>
    </IRSharp>
    <IRSharp>
      <pos x="-0.01401923788646682" y="-0.08428203230275508"/>
      <rot_deg z="-120"/>
      <noise var_k="3e-05" var_d="3e-05" offset="0.1881" gain="4.6779"/>
      <adc vref="2.56" bits="8" samples="10"/>
      <range min="0.07" max="1"/>
    </IRSharp>
    <IRSharp>
      <pos x="-0.06598076211353314" y="-0.0542820323027551"/>
      <rot_deg z="-120"/>
      <noise var_k="3e-05" var_d="3e-05" offset="0.1881" gain="4.6779"/>
      <adc vref="2.56" bits="8" samples="10"/>
      <range min="0.07" max="1"/>
    </IRSharp>
    <pair left="0" right="1"/>
    <pair left="2" right="3"/>
    <pair left="4" right="5"/>
  </sensors>
</robot>
