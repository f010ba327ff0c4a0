"""`omni-nav benchmark --quick` runs end to end as a subprocess and reports every figure."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import ROOT


def test_quick_benchmark_runs(tmp_path):
    out_json = tmp_path / "bench.json"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    proc = subprocess.run(
        [sys.executable, "-m", "scripts.cli", "benchmark", "--quick", "--peers",
         "--json", str(out_json)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for label in ("raw OmniNavEnv", "gym.make env", "vector env N=1", "vector env N=64",
                  "model tier: ray cast", "model tier: plant_step", "model tier: localize_step",
                  "SimCore.step", "model tier: ADC chain",
                  "the env's own code", "vector env own code",
                  "peak memory", "ratios", "machine:"):
        assert label in text, label
    fig = json.loads(out_json.read_text())
    assert fig["raw env"] > 0 and fig["gym.make env"] > 0
    assert set(fig["vector"]) == {"1", "64"} and all(v > 0 for v in fig["vector"].values())
    for n, (slowest, fastest) in fig["vector windows"].items():  # the median lies between
        assert 0 < slowest <= fig["vector"][n] <= fastest
    assert all(v > 0 for v in fig["components"].values())
    assert fig["tracemalloc peak MB"] > 0
    rz = fig["randomize"]
    assert rz["ideal"] > 0 and rz["realistic"] > 0 and len(rz["ratios"]) == 3
    us, ms = fig["raw env us per step"], fig["vector ms per step"]
    assert 0 < us["core"] < us["step"] and 0 < ms["core"] < ms["step"]
    assert "PointMaze_UMaze-v3" in fig  # None when gymnasium_robotics is not installed
