"""The model tier: one numba-free reference per physical model (numpy, scipy-free, filterpy).

Each module holds one model, with its paper equations cited where they are coded:

- ``kinematics``: eq. 13 both ways, the motion model (eq. 14) and its Jacobians (eq. 15-17),
  the one angle wrap (``wrap_angle``, ``wrap_angle_scalar``);
- ``motors``: first-order lag, acceleration and speed limits, slip factors, encoder counts;
- ``ir_sensor``: the GP2D120 chain, eq. 1-5 (voltage, slope, variances, ADC sums, distances);
- ``geometry``: sensor rays (section IV.C), the ray cast (eq. 6-8), swept-circle collisions,
  circle and box clearances, ``WallBatch``;
- ``noise``: the counter-based normals every tier draws the simulator's noise from;
- ``plant``: one control period of N simulated robots (motors, motion, encoders, IR);
- ``expected``, ``pairs``, ``fusion``, ``ekf``: expected readings (eq. 6-8), pair estimates
  (eq. 9, 10, 12), fusion (eq. 11), the EKF (eq. 14-21; filterpy for one robot, a batched numpy
  form);
- ``task``: route progress, reward terms, termination; ``observation``: the agent's vector.

``omni_env.engine`` compiles the same models into one fused kernel; tests hold the two equal
without sharing code. Nothing here imports numba.
"""
