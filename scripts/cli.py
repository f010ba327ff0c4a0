"""``omni-nav``: one entry point for every command-line job.

Each sub-command lives in its own module under ``scripts/`` with a ``main(argv) -> int`` that
parses its options (a dataclass, through tyro). ``omni-nav CMD --help`` shows a command's options.

User errors (a missing or malformed world file, an unknown agent or env id, a serial port that
does not open, a bad option value) are one line on stderr, ``omni-nav CMD: what is wrong``, with
exit code 2 and no traceback; commands check their inputs with the ``check_*`` helpers below
before any work starts. A traceback means a bug.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

__all__ = ["COMMANDS", "UserError", "check_choices", "check_env_id", "check_file",
           "check_kwargs", "check_world", "main", "parse_kwargs", "user_error"]


class UserError(Exception):
    """A mistake in a command's input: printed as one line, exit code 2."""

# sub-command -> (module, one-line summary)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("scripts.demo", "the main job: evaluate the agents on the default world, write a report"),
    "show": ("scripts.show", "draw a world: blocks, merged wall lines, start pose, route"),
    "make-suites": ("scripts.make_suites", "regenerate worlds/suites/{train,test} byte for byte"),
    "sensor-figures": ("scripts.sensor_figures", "the paper's Fig. 9-14 from the IR sensor model"),
    "localization-report": ("scripts.localization_report", "EKF vs odometry vs absolute RMSE"),
    "benchmark": ("scripts.benchmark", "steps/s and memory of the envs and their components"),
    "train": ("scripts.train", "train a PPO policy (stable-baselines3) on the vector env"),
    "evaluate": ("scripts.evaluate", "compare agents on a suite of worlds"),
    "paper": ("scripts.paper", "reproduce the paper's Fig. 3 and 4 in simulation"),
    "sim-server": ("scripts.sim_server", "the simulator as a UDP server in SimTwo's packet layout"),
    "robot-emulator": ("scripts.robot_emulator", "robot firmware emulator on a pseudo-terminal"),
    "gate": ("scripts.gate", "bridge a serial robot to the UDP link (the paper's Gate)"),
    "replay": ("scripts.replay", "replay a run log through a fresh localizer"),
    "calibrate-ir": ("scripts.calibrate_ir", "fit the GP2D120 model (eq. 1-5) to readings"),
    "calibration-sweep": ("scripts.calibration_sweep", "collect IR readings at known distances"),
    "record": ("scripts.record", "an MP4 or GIF of one episode (any agent, any world)"),
    "sweep": ("scripts.sweep", "evaluate agents x worlds x seeds (and train seeds) on Ray"),
    "train-goal": ("scripts.train_goal", "SAC + HER (stable-baselines3) on OmniEnv/NavGoal-v0"),
    "docs-figures": ("scripts.docs_figures", "rerun what the docs quote; check or list figures"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {summary}" for name, (_, summary) in COMMANDS.items())
    return f"usage: omni-nav COMMAND [options]\n\ncommands:\n{rows}\n"


def user_error(exc: BaseException) -> str | None:
    """The one-line message of an exception that is the user's doing, None for a bug."""
    from omni_env.errors import WorldFormatError

    if isinstance(exc, (UserError, WorldFormatError)):
        return str(exc)
    if isinstance(exc, FileNotFoundError):
        name = exc.filename if exc.filename is not None else str(exc)
        return f"no such file or directory: {name}" if exc.filename is not None else str(exc)
    if isinstance(exc, (IsADirectoryError, PermissionError)):
        return f"{exc.strerror}: {exc.filename}"
    if type(exc).__module__.startswith("gymnasium.error"):  # unknown ids, bad spec arguments
        return f"{type(exc).__name__}: {exc}"
    try:
        from serial import SerialException

        from omni_env.plants.errors import LinkError
    except ImportError:  # pragma: no cover - pyserial is a dependency
        return None
    if isinstance(exc, (SerialException, LinkError)):
        return str(exc)
    return None


def check_file(path: str | Path, what: str = "file") -> Path:
    """``path`` as an existing file, else a UserError."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{what} {str(path)!r} not found" if not p.exists()
                        else f"{what} {str(path)!r} is not a file")
    return p


def check_world(path: str | Path) -> Path:
    """A world file that exists, or the shipped world of that name (``omni_env.resources``);
    a UserError that lists the shipped worlds otherwise."""
    from omni_env.resources import find_file, shipped_worlds

    p = find_file(path)
    if not p.is_file():
        raise UserError(f"world file {str(path)!r} not found (shipped worlds, usable by name "
                        f"from any folder: {', '.join(shipped_worlds())})")
    return p


def check_choices(values: str | list[str], allowed: tuple[str, ...], what: str) -> list[str]:
    """A comma list (or list) of names, each one of ``allowed``; a UserError naming the bad one
    and the closest allowed name otherwise."""
    import difflib

    names = [v.strip() for v in (values.split(",") if isinstance(values, str) else values)]
    names = [v for v in names if v]
    if not names:
        raise UserError(f"no {what} given: use one or more of {', '.join(allowed)}")
    for v in names:
        if v not in allowed:
            close = difflib.get_close_matches(v, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UserError(f"unknown {what} {v!r}{hint}: use {', '.join(allowed)}")
    return names


def check_env_id(env_id: str) -> str:
    """A registered env id (after ``import omni_env``), else a UserError listing ours."""
    from gymnasium.envs.registration import registry

    import omni_env  # noqa: F401  (registers the ids)

    if env_id not in registry:
        ours = ", ".join(sorted(k for k in registry if k.startswith("OmniEnv/")))
        raise UserError(f"unknown env id {env_id!r}: use one of {ours}")
    return env_id


def parse_kwargs(items: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings as keyword arguments; VALUE is read as a Python literal when it is
    one (``rows=4``, ``rows=(3,5)``, ``slip=False``), else kept as a string."""
    import ast

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise UserError(f"expected KEY=VALUE with KEY a name, got {item!r}")
        try:
            out[key.strip()] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key.strip()] = value
    return out


def check_kwargs(env_id: str, kwargs: dict[str, Any], **fixed: Any) -> None:
    """Make (and close) the env once with the user's ``kwargs`` (and the command's ``fixed``
    ones), so a bad keyword argument or value is a UserError now rather than a traceback
    later."""
    import gymnasium as gym

    try:
        gym.make(env_id, **fixed, **kwargs).close()
    except (TypeError, ValueError) as exc:
        cause = exc.__cause__ or exc.__context__ or exc  # gymnasium re-raises the env's error
        raise UserError(f"{env_id} does not take {kwargs}: {cause}") from None


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in {"-h", "--help", "help"}:
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"omni-nav: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:
        print(f"omni-nav {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        message = user_error(exc)
        if message is None:
            raise
        print(f"omni-nav {name}: {' '.join(message.split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # python -m scripts.cli: the main of the module the commands import,
    # whose UserError is the one they raise (this file runs as __main__, a second copy)
    sys.exit(importlib.import_module("scripts.cli").main())
