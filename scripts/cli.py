"""``omni-nav``: one entry point for every command-line job.

Each sub-command lives in its own module under ``scripts/`` with a ``main(argv) -> int`` that
parses its options (a dataclass, through tyro). ``omni-nav CMD --help`` shows a command's options.
"""

from __future__ import annotations

import importlib
import sys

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
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {summary}" for name, (_, summary) in COMMANDS.items())
    return f"usage: omni-nav COMMAND [options]\n\ncommands:\n{rows}\n"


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
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
