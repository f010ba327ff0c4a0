"""Run logs: record every step of any env (simulated, UDP or hardware) to one file per episode.

Format (``docs/logs.md``): a file ``episode_NNNN.omnilog`` is

1. the magic line ``OMNILOG 1\\n``,
2. one line of JSON, the header (metadata, the record layout), ended by ``\\n``,
3. fixed-size little-endian binary records, one per reset or step, back to back.

The file is only ever appended to; records are written every ``flush_every`` steps (25 = one
second of robot time at 25 Hz), on any append more than a wall-clock second after the last write,
and at the end of an episode, so a crash loses at most the last second. ``load_log`` drops a
partial last record and says so (``RunLog.truncated_bytes``).

After each reset and step the recorder reads, from ``env.unwrapped``: the last RobotFrame
(``last_frame``, else ``frame`` or ``_frame``), the localizer's estimate (``last_estimate`` with
``pose`` and ``cov``, else ``info["pose_estimate"]`` / ``info["pose_cov"]``) and the wheel
references (``last_wheel_refs``, else the action through the env's ``action_to_wheels``); ground
truth is the frame's ``true_pose`` and ``info["ir_true"]``. What it had to take from a fallback
is listed in the header's ``missing``. Units: m, rad, s, m/s at the rim.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .errors import LogFormatError
from .frames import RobotFrame
from .robot import IRParams, RobotParams, VisionParams, WheelParams
from .wallmap import WallMap

__all__ = [
    "FORMAT_VERSION",
    "KIND_RESET",
    "KIND_STEP",
    "MAGIC",
    "LogWriter",
    "RunLog",
    "RunRecorder",
    "list_logs",
    "load_log",
    "package_version",
    "record_dtype",
    "robot_from_dict",
    "robot_to_dict",
    "to_json_data",
]

MAGIC = b"OMNILOG 1\n"
FORMAT_VERSION = 1
KIND_RESET = 0
KIND_STEP = 1
SUFFIX = ".omnilog"


def record_dtype(n_sensors: int = 6) -> np.dtype:
    """The packed little-endian record layout for ``n_sensors`` IR sensors (docs/logs.md)."""
    n = int(n_sensors)
    return np.dtype(
        [
            ("kind", "u1"),  # KIND_RESET or KIND_STEP
            ("collision", "u1"),
            ("terminated", "u1"),
            ("truncated", "u1"),
            ("seq", "<i8"),
            ("flags", "<i8"),
            ("t", "<f8"),  # robot time [s]
            ("wall_time", "<f8"),  # host clock, Unix time [s]
            ("encoders", "<i8", (3,)),  # increments over the period [counts]
            ("ir_adc", "<i8", (n,)),  # raw ADC sums (eq. 1)
            ("ir", "<f8", (n,)),  # distances [m], NaN = invalid
            ("action", "<f8", (3,)),  # the action as given to step, NaN at reset
            ("wheel_refs", "<f8", (3,)),  # rim speed references [m/s], NaN at reset
            ("true_pose", "<f8", (3,)),  # ground truth (x, y, theta), NaN when absent
            ("ir_true", "<f8", (n,)),  # exact distances [m], NaN when absent
            ("pose", "<f8", (3,)),  # estimate (x, y, theta) [m, m, rad]
            ("cov", "<f8", (3, 3)),  # estimate covariance
            ("reward", "<f8"),
        ]
    )


def _dtype_to_json(dt: np.dtype) -> list:
    return [[n, dt.fields[n][0].base.str, list(dt.fields[n][0].shape)] for n in dt.names]


def _dtype_from_json(fields: list) -> np.dtype:
    return np.dtype([(str(n), str(t), tuple(s)) for n, t, s in fields])


# ------------------------------------------------------------------------ JSON helpers


def to_json_data(x: Any) -> Any:
    """Plain JSON data from dataclasses, arrays, paths and numbers (non-finite floats -> None)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_json_data(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): to_json_data(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_json_data(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_json_data(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if x is None or isinstance(x, str):
        return x
    if isinstance(x, Path):
        return str(x)
    return repr(x)


def robot_to_dict(robot: RobotParams) -> dict:
    """The frozen dataclasses of ``RobotParams`` as nested JSON-safe dicts (floats exact)."""
    return to_json_data(robot)


def robot_from_dict(d: dict) -> RobotParams:
    """Inverse of ``robot_to_dict``; unknown keys are an error, missing ones take defaults."""
    d = dict(d)
    wheels = dict(d.pop("wheels", {}))
    if "angles" in wheels:
        wheels["angles"] = tuple(float(a) for a in wheels["angles"])
    sensors = tuple(IRParams(**s) for s in d.pop("sensors", ())) or None
    pairs = tuple(tuple(int(i) for i in p) for p in d.pop("pairs", ())) or None
    kw: dict[str, Any] = dict(d, wheels=WheelParams(**wheels))
    if "vision" in d:  # logs from before the vision block keep the default
        kw["vision"] = VisionParams(**d["vision"])
    if sensors is not None:
        kw["sensors"] = sensors
    if pairs is not None:
        kw["pairs"] = pairs
    return RobotParams(**kw)


def package_version() -> str:
    """The installed omni-nav version, or ``"unknown"``."""
    try:
        from importlib.metadata import version

        return version("omni-nav")
    except Exception:  # noqa: BLE001 - not installed: a source checkout
        return "unknown"


# ------------------------------------------------------------------------ writing


def _blank(dt: np.dtype) -> np.ndarray:
    """A 0-d record of ``dt``: floats NaN, integers 0."""
    r = np.zeros((), dt)
    for name in dt.names:
        if dt[name].base.kind == "f":
            r[name] = np.nan
    return r


class LogWriter:
    """Append fixed-size records to one ``.omnilog`` file.

    Records are buffered and written (``flush``) every ``flush_every`` records and whenever
    ``max_delay`` wall-clock seconds have passed since the last write; ``fsync=True`` also asks the
    OS to put them on disk (survives a power cut, costs a disk sync per flush).
    """

    def __init__(
        self,
        path: str | Path,
        header: dict,
        n_sensors: int,
        flush_every: int = 25,
        max_delay: float = 1.0,
        fsync: bool = False,
    ) -> None:
        if flush_every < 1:
            raise ValueError("flush_every must be >= 1")
        self.path = Path(path)
        self.dtype = record_dtype(n_sensors)
        self.flush_every = int(flush_every)
        self.max_delay = float(max_delay)
        self.fsync = bool(fsync)
        header = dict(
            header,
            format="omnilog",
            format_version=FORMAT_VERSION,
            n_sensors=int(n_sensors),
            record_size=self.dtype.itemsize,
            fields=_dtype_to_json(self.dtype),
            flush_every=self.flush_every,
        )
        text = json.dumps(to_json_data(header), allow_nan=False, separators=(",", ":"))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # kept open for the whole episode; mode "x": never overwrite a log
        self._file = open(self.path, "xb")  # noqa: SIM115
        self._file.write(MAGIC + text.encode("utf-8") + b"\n")
        self._buf = np.zeros(self.flush_every, self.dtype)
        self._n = 0
        self.records = 0
        self._last = time.monotonic()
        self._sync()

    def blank(self) -> np.ndarray:
        """A record with every float NaN and every integer 0, to fill and ``append``."""
        return _blank(self.dtype)

    def append(self, record: np.ndarray | np.void) -> None:
        if self._file.closed:
            raise ValueError(f"{self.path}: log is closed")
        self._buf[self._n] = record
        self._n += 1
        self.records += 1
        if self._n == self.flush_every or time.monotonic() - self._last >= self.max_delay:
            self.flush()

    def flush(self) -> None:
        if self._n and not self._file.closed:
            self._file.write(self._buf[: self._n].tobytes())
            self._n = 0
            self._sync()

    def _sync(self) -> None:
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._last = time.monotonic()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    @property
    def closed(self) -> bool:
        return self._file.closed


# ------------------------------------------------------------------------ reading


@dataclass(frozen=True, eq=False)
class RunLog:
    """One episode: the header and one row per record (row 0 is the reset).

    Array attributes have one leading row per record, ``len(log)`` rows; ``steps`` selects the
    step rows. Units as in ``record_dtype``.
    """

    path: Path
    header: dict
    kind: np.ndarray
    collision: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    seq: np.ndarray
    flags: np.ndarray
    t: np.ndarray
    wall_time: np.ndarray
    encoders: np.ndarray
    ir_adc: np.ndarray
    ir: np.ndarray
    action: np.ndarray
    wheel_refs: np.ndarray
    true_pose: np.ndarray
    ir_true: np.ndarray
    pose: np.ndarray
    cov: np.ndarray
    reward: np.ndarray
    truncated_bytes: int = 0  # size of a dropped partial last record [bytes]

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def steps(self) -> np.ndarray:
        """(len,) bool mask of step records."""
        return self.kind == KIND_STEP

    @property
    def has_truth(self) -> np.ndarray:
        """(len,) bool: a ground-truth pose is present."""
        return np.all(np.isfinite(self.true_pose), axis=-1)

    @property
    def robot(self) -> RobotParams:
        return robot_from_dict(self.header["robot"])

    @property
    def walls(self) -> WallMap | None:
        w = self.header.get("world", {}).get("walls")
        if w is None:
            return None
        return WallMap(np.asarray(w["lines"], float).reshape(-1, 4), w["visible_from_low"])

    @property
    def localizer_init(self) -> tuple[np.ndarray, np.ndarray]:
        """(pose (3,), cov (3, 3)) the localizer started from: the reset record's estimate."""
        i = int(np.flatnonzero(self.kind == KIND_RESET)[0]) if np.any(self.kind == 0) else 0
        return self.pose[i].copy(), self.cov[i].copy()

    def frame(self, i: int) -> RobotFrame:
        """Record ``i`` as the RobotFrame the env produced."""
        tp = self.true_pose[i]
        return RobotFrame(
            t=float(self.t[i]),
            seq=int(self.seq[i]),
            encoders=self.encoders[i].copy(),
            ir_adc=self.ir_adc[i].copy(),
            ir=self.ir[i].copy(),
            collision=bool(self.collision[i]),
            true_pose=tp.copy() if np.all(np.isfinite(tp)) else None,
            flags=int(self.flags[i]),
        )

    def frames(self, steps_only: bool = True) -> list[RobotFrame]:
        idx = np.flatnonzero(self.steps) if steps_only else range(len(self))
        return [self.frame(int(i)) for i in idx]


MAX_HEADER = 1 << 20  # [bytes] longest header line
MAX_FIELDS = 256  # record fields
MAX_RECORD = 1 << 16  # [bytes] largest record


def _read_header(f, path: Path) -> dict:
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        raise LogFormatError(path, f"not an omnilog file (magic {magic!r})")
    line = f.readline(MAX_HEADER + 1)
    if len(line) > MAX_HEADER:
        raise LogFormatError(path, f"header longer than {MAX_HEADER} bytes")
    if not line.endswith(b"\n"):
        raise LogFormatError(path, "header incomplete (the run stopped before it was written)")
    try:
        header = json.loads(line)
    except (ValueError, RecursionError) as e:
        raise LogFormatError(path, f"header is not JSON: {str(e)[:80]}") from None
    if not isinstance(header, dict):
        raise LogFormatError(path, f"header must be a JSON object, got {type(header).__name__}")
    version = header.get("format_version", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise LogFormatError(path, f"format_version must be an integer, got {version!r:.40}")
    if version > FORMAT_VERSION:
        raise LogFormatError(path, f"format version {version} is newer than this reader "
                                   f"({FORMAT_VERSION})")
    return header


def _header_dtype(header: dict, path: Path) -> np.dtype:
    """The record layout the header declares, checked (``LogFormatError`` says what is wrong)."""
    fields = header.get("fields")
    if not isinstance(fields, list) or not fields:
        raise LogFormatError(path, "header 'fields' must be a non-empty list of "
                                   "[name, dtype, shape] (the record layout)")
    if len(fields) > MAX_FIELDS:
        raise LogFormatError(path, f"header 'fields' lists {len(fields)} fields, at most "
                                   f"{MAX_FIELDS}")
    for k, fld in enumerate(fields):
        ok = (isinstance(fld, list) and len(fld) == 3 and isinstance(fld[0], str)
              and isinstance(fld[1], str) and isinstance(fld[2], list)
              and all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= 1024
                      for d in fld[2]) and len(fld[2]) <= 3)
        if not ok:
            raise LogFormatError(path, f"header 'fields' entry {k} must be [name, dtype, shape] "
                                       f"with a shape of at most 3 sizes in 0..1024, got "
                                       f"{fld!r:.60}")
    try:
        dt = _dtype_from_json(fields)
    except (TypeError, ValueError, KeyError) as e:
        raise LogFormatError(path, f"header 'fields' is not a record layout: {str(e)[:80]}") from None
    if dt.hasobject or not 0 < dt.itemsize <= MAX_RECORD:
        raise LogFormatError(path, f"record layout of {dt.itemsize} bytes: expected plain "
                                   f"numbers, 1 to {MAX_RECORD} bytes")
    size = header.get("record_size")
    if size != dt.itemsize:
        raise LogFormatError(path, f"record layout of {dt.itemsize} bytes, header says "
                                   f"record_size {size!r:.40}")
    return dt


def list_logs(directory: str | Path) -> list[Path]:
    """The ``.omnilog`` files of a directory, in episode order."""
    return sorted(Path(directory).glob(f"*{SUFFIX}"))


def load_log(path: str | Path) -> RunLog:
    """Read one episode log; a directory holding exactly one log is accepted too.

    A partial last record (the run was killed mid-write) is dropped and counted in
    ``truncated_bytes``.
    """
    p = Path(path)
    if p.is_dir():
        logs = list_logs(p)
        if len(logs) != 1:
            raise LogFormatError(p, f"{len(logs)} logs in the directory; name one of them")
        p = logs[0]
    try:
        with open(p, "rb") as f:
            header = _read_header(f, p)
            dt = _header_dtype(header, p)
            body = f.read()
    except OSError as e:
        raise LogFormatError(p, f"cannot read: {e.strerror or e}") from None
    names = {f.name for f in dataclasses.fields(RunLog)}
    missing = names - set(dt.names) - {"path", "header", "truncated_bytes"}
    if missing:
        raise LogFormatError(p, f"fields missing from the log: {sorted(missing)}")
    _check_layout(dt, p)
    n = len(body) // dt.itemsize
    rec = np.frombuffer(body, dtype=dt, count=n)
    cols = {name: np.ascontiguousarray(rec[name]) for name in dt.names if name in names}
    for b in ("collision", "terminated", "truncated"):
        cols[b] = cols[b].astype(bool)
    log = RunLog(path=p, header=header, truncated_bytes=len(body) - n * dt.itemsize, **cols)
    _check_header_robot_and_walls(log, p)
    return log


def _check_layout(dt: np.dtype, path: Path) -> None:
    """The fields of ``record_dtype`` with their types and shapes (any sensor count)."""
    ir = dt.fields["ir"][0]
    if len(ir.shape) != 1:
        raise LogFormatError(path, f"field 'ir' must be one-dimensional, got shape {ir.shape}")
    want = record_dtype(ir.shape[0])
    for name in want.names:
        got, exp = dt.fields[name][0], want.fields[name][0]
        if got != exp:
            raise LogFormatError(path, f"field {name!r} is {got.base.str}{got.shape}, expected "
                                       f"{exp.base.str}{exp.shape}")


def _check_header_robot_and_walls(log: RunLog, path: Path) -> None:
    """The header's robot within the robot files' ranges, its wall map finite (or absent)."""
    from .errors import WorldFormatError
    from .robot_xml import parse_robot, robot_to_xml

    if "robot" in log.header:
        try:
            parse_robot(robot_to_xml(log.robot))  # the robot files' range checks
        except (TypeError, ValueError, AttributeError, KeyError) as e:
            what = e.what if isinstance(e, WorldFormatError) else str(e)
            raise LogFormatError(path, f"header 'robot' is not a usable robot: {what[:120]}") from None
    try:
        walls = log.walls
    except (TypeError, ValueError, AttributeError, KeyError) as e:
        raise LogFormatError(path, f"header 'world.walls' is not a wall map: {str(e)[:80]}") from None
    if walls is not None and not np.all(np.isfinite(walls.lines)):
        raise LogFormatError(path, "header 'world.walls' has non-finite lines")


# ------------------------------------------------------------------------ the wrapper


_FRAME_ATTRS = ("last_frame", "frame", "_frame")
_ESTIMATE_ATTRS = ("last_estimate", "estimate", "_estimate")
_REFS_ATTRS = ("last_wheel_refs", "last_refs", "wheel_refs", "_wheel_refs")


def _first_attr(obj: Any, names: tuple[str, ...]) -> Any:
    for n in names:
        v = getattr(obj, n, None)
        if v is not None:
            return v
    return None


def _vec(x: Any, n: int) -> np.ndarray:
    if x is None:
        return np.full(n, np.nan)
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    return a if a.size == n else np.full(n, np.nan)


class RunRecorder(gym.Wrapper):
    """Record every episode of ``env`` to ``directory/episode_NNNN.omnilog``.

    Works on any single env exposing the RobotFrame and the estimate (see the module docstring);
    what it could not find is listed in the header's ``missing`` and left NaN / 0 in the records.

    Args:
        env: the env (gym.make'd or not).
        directory: where the logs go (created); existing logs are never overwritten, new episodes
            take the next free number.
        flush_every: records per write (25 = 1 s at 25 Hz).
        fsync: also sync to disk on each write.
        metadata: extra JSON-safe data for every header (``header["user"]``).
    """

    def __init__(
        self,
        env: gym.Env,
        directory: str | Path,
        flush_every: int = 25,
        fsync: bool = False,
        metadata: dict | None = None,
    ) -> None:
        super().__init__(env)
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.flush_every = flush_every
        self.fsync = fsync
        self.metadata = dict(metadata or {})
        self.writer: LogWriter | None = None
        self.paths: list[Path] = []
        self._episode = 0

    # -- what the env exposes
    def _robot(self) -> RobotParams | None:
        u = self.env.unwrapped
        robot = getattr(u, "robot", None)
        if not isinstance(robot, RobotParams):
            robot = getattr(getattr(u, "world", None), "robot", None)
        return robot if isinstance(robot, RobotParams) else None

    def _header(self, seed: int | None, options: dict | None, missing: list[str]) -> dict:
        u = self.env.unwrapped
        world = getattr(u, "world", None)
        robot = self._robot()
        spec = getattr(self.env, "spec", None) or getattr(u, "spec", None)
        wdict: dict[str, Any] = {}
        if world is not None:
            walls = getattr(world, "walls", None)
            wdict = {
                "name": getattr(world, "name", None),
                "path": getattr(world, "source", None),
                "start": getattr(world, "start", None),
                "route": getattr(world, "route", None),
                "walls": None if walls is None else {
                    "lines": walls.lines, "visible_from_low": walls.visible_from_low},
            }
        try:
            np_seed = u.np_random_seed
        except Exception:  # noqa: BLE001 - older envs
            np_seed = None
        return {
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "package": {"name": "omni-nav", "version": package_version()},
            "episode": self._episode,
            "seed": seed,
            "np_random_seed": np_seed if isinstance(np_seed, (int, np.integer)) else None,
            "reset_options": options,
            "env_id": getattr(spec, "id", None),
            "env_kwargs": getattr(spec, "kwargs", None),
            "env_class": f"{type(u).__module__}.{type(u).__qualname__}",
            "action_mode": getattr(u, "action_mode", None),
            "period": getattr(robot, "period", None),
            "world": wdict,
            "robot": None if robot is None else robot_to_dict(robot),
            "missing": missing,
            "user": self.metadata,
        }

    def _fill(self, rec: np.void, info: dict, missing: set[str]) -> None:
        u = self.env.unwrapped
        n = rec["ir"].shape[0]
        frame = _first_attr(u, _FRAME_ATTRS)
        if isinstance(frame, RobotFrame):
            rec["t"], rec["seq"], rec["flags"] = frame.t, frame.seq, frame.flags
            rec["encoders"] = np.asarray(frame.encoders, np.int64)
            rec["ir_adc"] = np.asarray(frame.ir_adc, np.int64)
            rec["ir"] = np.asarray(frame.ir, np.float64)
            rec["collision"] = bool(frame.collision)
            truth = frame.true_pose  # None: no ground truth (info's true_pose may be a stand-in)
        else:
            missing.add("last_frame")
            rec["ir"] = _vec(info.get("ir_measured"), n)
            rec["collision"] = bool(info.get("collision", False))
            truth = info.get("true_pose")
        rec["true_pose"] = _vec(truth, 3)
        rec["ir_true"] = _vec(info.get("ir_true"), n)
        est = _first_attr(u, _ESTIMATE_ATTRS)
        if est is not None and getattr(est, "pose", None) is not None:
            rec["pose"] = _vec(est.pose, 3)
            rec["cov"] = np.asarray(est.cov, np.float64).reshape(3, 3)
        else:
            missing.add("last_estimate")
            rec["pose"] = _vec(info.get("pose_estimate"), 3)
            cov = info.get("pose_cov")
            rec["cov"] = np.full((3, 3), np.nan) if cov is None else np.asarray(cov, float)

    def _wheel_refs(self, action: Any, missing: set[str]) -> np.ndarray:
        u = self.env.unwrapped
        refs = _first_attr(u, _REFS_ATTRS)
        if refs is not None:
            return _vec(refs, 3)
        missing.add("last_wheel_refs")
        robot = self._robot()
        a = _vec(action, 3)
        if robot is None or not np.all(np.isfinite(a)):
            return np.full(3, np.nan)
        from .env import action_to_wheels  # the env's own scaling (docs/architecture.md)

        mode = getattr(u, "action_mode", "wheels")
        return np.asarray(action_to_wheels(np.clip(a, -1.0, 1.0), mode, robot), np.float64)

    # -- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._close_writer()
        robot = self._robot()
        n = robot.n_sensors if robot is not None else len(np.atleast_1d(
            info.get("ir_measured", np.zeros(6))))
        missing: set[str] = set()
        rec = _blank(record_dtype(n))  # filled before the header: it lists what is missing
        rec["kind"] = KIND_RESET
        rec["wall_time"] = time.time()
        self._fill(rec, info, missing)
        if robot is None:
            missing.add("robot")
        if _first_attr(self.env.unwrapped, _REFS_ATTRS) is None:
            missing.add("last_wheel_refs")  # computed from the action by the env's scaling
        while True:
            path = self.directory / f"episode_{self._episode:04d}{SUFFIX}"
            if not path.exists():
                break
            self._episode += 1
        header = self._header(seed, options, sorted(missing))
        w = LogWriter(path, header, n, self.flush_every, fsync=self.fsync)
        w.append(rec)
        w.flush()
        self.writer = w
        self.paths.append(path)
        self._episode += 1
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        w = self.writer
        if w is None:
            raise RuntimeError("RunRecorder.step before reset")
        rec = w.blank()
        rec["kind"] = KIND_STEP
        rec["wall_time"] = time.time()
        missing: set[str] = set()
        self._fill(rec, info, missing)
        rec["action"] = _vec(action, 3)
        rec["wheel_refs"] = self._wheel_refs(action, missing)
        rec["reward"] = float(reward)
        rec["terminated"], rec["truncated"] = bool(terminated), bool(truncated)
        w.append(rec)
        if terminated or truncated:
            w.flush()
        return obs, reward, terminated, truncated, info

    def _close_writer(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def close(self) -> None:
        self._close_writer()
        super().close()
