"""omni-nav record (imageio + ffmpeg) and gymnasium's RecordVideo (moviepy), the video extra."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import omni_env  # noqa: F401
from scripts import cli

pytest.importorskip("imageio_ffmpeg", reason="the video extra is not installed")


def _frames(path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(path) as reader:
        return [np.asarray(f) for f in reader]


def test_record_writes_a_playable_mp4_and_gif(tmp_path, capsys) -> None:
    assert cli.main(["record", "--world", "corridor.xml", "--max-steps", "40",
                     "--out", str(tmp_path)]) == 0
    frames = _frames(tmp_path / "waypoint_corridor_seed0.mp4")
    assert len(frames) == 41 and frames[0].shape[2] == 3
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).sum() > 0  # the robot moved
    assert cli.main(["record", "--agent", "random", "--world", "mazes/tiny_4x4.txt",
                     "--format", "gif", "--every", "5", "--max-steps", "20",
                     "--out", str(tmp_path)]) == 0
    assert len(_frames(tmp_path / "random_tiny_4x4_seed0.gif")) == 5  # steps 0, 5, 10, 15, 20
    out = capsys.readouterr().out
    assert "did not finish after 40 steps" in out


def test_record_rejects_bad_input_before_work(tmp_path, capsys) -> None:
    for argv, what in ((["--agent", "waypiont"], "did you mean 'waypoint'"),
                       (["--format", "avi"], "unknown format 'avi'"),
                       (["--world", "nope.xml"], "'nope.xml' not found")):
        assert cli.main(["record", *argv, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert what in err and err.count("\n") == 1
    assert not list(tmp_path.iterdir())


def test_gymnasium_record_video_works_with_the_extra(tmp_path) -> None:
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(
        gym.make("OmniEnv/Nav-v0", world="corridor.xml", render_mode="rgb_array",
                 max_episode_steps=30),
        str(tmp_path / "videos"), episode_trigger=lambda k: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        *_, term, trunc, _ = env.step(np.array([0.5, -0.5, 0.0]))
        done = term or trunc
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert len(_frames(video)) >= 30
