"""The engine tier: all compiled (numba) code of omni-nav, and nothing else imports numba.

- ``schema``: the declared per-robot records (state, plant and localizer parameters) from
  which the Python views and the kernel's field access both derive;
- ``core``: ``SimCore``, N robots stepped by one fused kernel per period (plant, localizer,
  task, observation), the engine of both envs;
- row functions inlined into the core: ``plant`` (motors, motion, encoders, IR chain),
  ``geometry`` (one beam's cast, one circle's sweep), ``noise`` (counter-based normals),
  ``localizer`` (odometry, EKF, pairs, fusion), ``task``, ``observation``;
- ``arena`` (reference-count-free views), ``threads`` (one range of robots per core).

The numba-free reference of every row function is in ``omni_env.model``.
"""
