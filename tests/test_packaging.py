"""A plain (non-editable) install works from any folder: the wheel carries the worlds, robots and
suites, and nothing reads files beside the source tree.

The wheel is built from this checkout and installed with ``--no-deps`` into a fresh venv whose
dependencies come from the test's own environment (its site-packages appended by a ``.pth``
file: no download, no torch reinstall). The editable install of the test environment is not
active there (``.pth`` files of an appended folder are not run), so ``omni_env`` is the wheel's.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest
from conftest import ROOT

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg", "PYTHONPATH": ""}
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=False)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(python, omni-nav) of a fresh venv with the wheel installed."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"  # a copy: setuptools leaves build/ and *.egg-info in the tree it builds
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("omni_env", "baselines", "scripts"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
          "-w", str(dist), str(src)], cwd=base)
    (wheel,) = dist.glob("omni_nav-*.whl")
    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.check_output(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        text=True).strip())
    (site / "_omni_nav_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
         cwd=base)
    _share_numba_cache(ROOT / "omni_env", site / "omni_env")
    return py, env_dir / "bin" / "omni-nav"


def _share_numba_cache(src: Path, dst: Path) -> None:
    """Give the installed package the checkout's compiled kernels, as a second run on the same
    machine would have them: numba keys its on-disk cache by the source file's mtime and size,
    so the installed sources (the same bytes) get the checkout's mtimes and its cache files.
    Not a shortcut around the install: only the compile time (minutes) is saved."""
    for cache in src.rglob("__pycache__/*.nb[ic]"):
        rel = cache.parent.parent.relative_to(src)
        target = dst / rel / "__pycache__"
        target.mkdir(exist_ok=True)
        shutil.copy2(cache, target / cache.name)
    for source in src.rglob("*.py"):
        installed = dst / source.relative_to(src)
        if installed.is_file() and installed.read_bytes() == source.read_bytes():
            st = source.stat()
            os.utime(installed, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_wheel_ships_the_worlds(installed) -> None:
    (wheel,) = (installed[0].parents[2] / "dist").glob("omni_nav-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {str(p.relative_to(ROOT)).replace("\\", "/")
               for p in (ROOT / "omni_env" / "worlds").rglob("*") if p.is_file()}
    assert shipped and shipped <= names
    assert "baselines/models/ppo_omni.zip" in names


def test_installed_env_from_another_folder(installed, tmp_path) -> None:
    py, _ = installed
    code = (
        "import gymnasium as gym, numpy as np, omni_env, pathlib\n"
        "assert 'site-packages' in omni_env.__file__, omni_env.__file__\n"
        "for kw in ({}, {'world': 'corridor.xml'}, {'world': 'worlds/pillars.xml'}):\n"
        "    env = gym.make('OmniEnv/PaperMaze-v0' if not kw else 'OmniEnv/Nav-v0', **kw)\n"
        "    obs, info = env.reset(seed=0)\n"
        "    for _ in range(20):\n"
        "        obs, r, term, trunc, info = env.step(np.zeros(3))\n"
        "    assert 'is_success' in info and np.all(np.isfinite(obs))\n"
        "    env.close()\n"
        "print(omni_env.__file__)\n"
    )
    out = _run([str(py), "-c", code], cwd=tmp_path).stdout
    assert str(ROOT) not in out


def test_installed_demo_writes_where_asked(installed, tmp_path) -> None:
    _, omni_nav = installed
    _run([str(omni_nav), "demo", "--out", "report", "--episodes", "1"], cwd=tmp_path, timeout=600)
    assert (tmp_path / "report" / "report.md").is_file()
    site = installed[0].parents[1]
    assert not list(site.rglob("report.md"))  # nothing written into the install tree
