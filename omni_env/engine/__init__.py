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

from __future__ import annotations

import hashlib
from pathlib import Path


def _drop_stale_kernel_caches() -> None:
    """Delete numba's cached kernels here when any source they are compiled from changed.

    numba keys a cached function by its own file only, but the fused kernel inlines row
    functions of other modules (and the model's angle wrap and constants): after an edit of
    ``engine/plant.py`` alone it would load the old kernel. A digest of every source the
    kernels read is kept beside the cache; when it differs the cache is cleared and rebuilt.
    """
    pkg = Path(__file__).resolve().parent
    cache = pkg / "__pycache__"
    sources = sorted([*pkg.glob("*.py"), *(pkg.parent / "model").glob("*.py"),
                      pkg.parent / "wallmap.py"])
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()
    stamp = cache / "kernels.sources.sha256"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
            f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: its sources do not change either
        pass


_drop_stale_kernel_caches()
