"""Fuzzing the inputs omni-nav trusts nothing of: world, robot and log files, and datagrams.

A seeded corpus fuzzer (``numpy.random.default_rng(seed)``): the shipped files are mutated (hostile
numbers such as ``1e308``, ``nan`` or a 400-digit integer, deleted or duplicated spans, broken
tags, ``file=`` references that leave the folder, random bytes) and loaded. Every outcome is one of

- ``ok``: it loaded (then, for worlds and robots, an env is built and stepped, whose observation
  must stay finite);
- ``rejected``: the documented error (``WorldFormatError``, ``LogFormatError``), naming the file,
  or the env's ``NoPathError`` for a world whose goal cannot be reached;
- ``uncaught``: anything else: a bug (the target is 0).

Datagrams go to a live ``sim-server`` and a live ``gate`` (against the robot emulator) on real UDP
loopback: random bytes, SimTwo packets with NaN / inf / huge / denormal fields, e-stop and vision
datagrams, from the pinned client and from an intruder. Both must stay alive and count every
datagram.

``python scripts/fuzz_safety.py [--worlds 500 --robots 200 --logs 200 --datagrams 20000]`` prints
the figures; ``tests/test_fuzz.py`` runs small seeded versions of the same functions.
"""

from __future__ import annotations

import json
import math
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ROOT / "worlds"

__all__ = ["FuzzResult", "adversarial_datagrams", "fuzz_gate", "fuzz_logs", "fuzz_robots",
           "fuzz_sim_server", "fuzz_worlds", "mutate"]

HOSTILE_NUMBERS = ["1e308", "-1e308", "1e-300", "nan", "inf", "-inf", "1" * 400, "0", "-1",
                   "1e9", "-0", "abc", "", "1/0", "2**1000", "0x10", "1e-6", "100000"]
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d*)?(?:[eE][+-]?\d+)?")


@dataclass
class FuzzResult:
    """Outcomes of one fuzz run; ``uncaught`` lists (what, exception) of the bugs found."""

    cases: int = 0
    outcomes: Counter = field(default_factory=Counter)
    uncaught: list[tuple[str, str]] = field(default_factory=list)

    def add(self, outcome: str, what: str = "", exc: BaseException | None = None) -> None:
        self.cases += 1
        self.outcomes[outcome] += 1
        if outcome == "uncaught":
            self.uncaught.append((what, f"{type(exc).__name__}: {str(exc)[:200]}"))

    def line(self, name: str) -> str:
        o = self.outcomes
        return (f"{name:18s} {self.cases:6d} cases: {o['ok']:5d} ok, {o['rejected']:5d} rejected "
                f"with a clear error, {o['uncaught']:3d} uncaught")


def mutate(text: str, rng: np.random.Generator, n_ops: int | None = None) -> str:
    """A hostile variant of ``text`` (1 to 3 random mutations)."""
    for _ in range(int(rng.choice([1, 1, 2, 3])) if n_ops is None else n_ops):
        op = int(rng.integers(0, 13))
        numbers = list(NUMBER.finditer(text))
        if op >= 10 and numbers:  # a plausible variation: the file should still work
            m = numbers[int(rng.integers(0, len(numbers)))]
            v = float(m.group()) * float(rng.choice([0.5, 0.9, 1.1, 2.0, -1.0]))
            text = text[:m.start()] + repr(v) + text[m.end():]
        elif (op <= 2 or op == 9) and numbers:  # a hostile number in place of one
            m = numbers[int(rng.integers(0, len(numbers)))]
            text = text[:m.start()] + HOSTILE_NUMBERS[int(rng.integers(0, len(HOSTILE_NUMBERS)))] \
                + text[m.end():]
        elif op == 3 and text:  # delete a span
            i = int(rng.integers(0, len(text)))
            text = text[:i] + text[i + int(rng.integers(1, 40)):]
        elif op == 4:  # duplicate a line (many times: big files, duplicate tags)
            lines = text.splitlines(keepends=True)
            if lines:
                k = int(rng.integers(0, len(lines)))
                lines[k:k] = [lines[k]] * int(rng.choice([1, 2, 50]))
                text = "".join(lines)
        elif op == 5:  # a file= that leaves the folder, or a missing one
            ref = ["../../etc/passwd", "/etc/passwd", "../x.xml", "nope.xml", "", "."][
                int(rng.integers(0, 6))]
            text = re.sub(r'file=(["\'])[^"\']*\1', f'file="{ref}"', text, count=1) \
                if "file=" in text else text.replace("<obstacles>", f'<obstacles file="{ref}">', 1)
        elif op == 6 and text:  # random bytes
            i = int(rng.integers(0, len(text)))
            junk = "".join(chr(int(c)) for c in rng.integers(1, 0x2FF, int(rng.integers(1, 8))))
            text = text[:i] + junk + text[i:]
        elif op == 7:  # an unknown or broken tag
            i = int(rng.integers(0, len(text) + 1))
            text = text[:i] + ["<x/>", "<", "</scene>", "<!ENTITY a 'b'>", "&amp;", "<a b='1'"][
                int(rng.integers(0, 6))] + text[i:]
        elif op == 8 and text:  # truncate
            text = text[:int(rng.integers(0, len(text)))]
    return text


def _corpus(kind: str) -> list[Path]:
    if kind == "robot":
        return sorted((WORLDS / "robots").glob("*.xml"))
    return sorted([*WORLDS.glob("*.xml"), *(WORLDS / "mazes").glob("*.txt"),
                   *sorted((WORLDS / "suites" / "test").glob("*.xml"))[:3]])


def _check_env(world, steps: int = 5) -> None:
    """Build and step an env on ``world``; a non-finite observation is a bug."""
    from omni_env.env import OmniNavEnv

    env = OmniNavEnv(world)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(steps):
            obs, *_ = env.step(np.array([0.3, -0.3, 0.1]))
        if not np.all(np.isfinite(obs)):
            raise FloatingPointError(f"non-finite observation {obs}")
    finally:
        env.close()


def _fuzz_files(kind: str, n: int, seed: int, envs: bool) -> FuzzResult:
    from omni_env.errors import WorldFormatError
    from omni_env.planner import NoPathError
    from omni_env.robot_xml import load_robot
    from omni_env.world_xml import load_world

    rng = np.random.default_rng(seed)
    corpus = _corpus(kind)
    texts = [(p, p.read_text()) for p in corpus]
    out = FuzzResult()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        robots = folder / "robots"
        robots.mkdir()
        for p in (WORLDS / "robots").glob("*.xml"):  # the worlds' robot references resolve
            (robots / p.name).write_text(p.read_text())
        for k in range(n):
            src, text = texts[k % len(texts)]
            path = folder / f"case_{k:05d}{src.suffix}"
            path.write_text(mutate(text, rng), encoding="utf-8", errors="surrogatepass")
            try:
                if kind == "robot":
                    robot = load_robot(path)
                    if envs:
                        _check_env(load_world(WORLDS / "empty_room.xml", robot=robot))
                else:
                    world = load_world(path)
                    if envs:
                        _check_env(world)
                out.add("ok")
            except (WorldFormatError, NoPathError):  # NoPathError: a goal nobody can reach
                out.add("rejected")
            except Exception as e:  # noqa: BLE001 - the point: anything else is a finding
                out.add("uncaught", f"{src.name} -> {path.name}", e)
                (folder.parent / f"omni_fuzz_{kind}_{k:05d}{src.suffix}").write_text(
                    path.read_text())
    return out


def fuzz_worlds(n: int = 500, seed: int = 0, envs: bool = True) -> FuzzResult:
    """``n`` mutated world files (scenes and maze texts) loaded (and, if they load, stepped)."""
    return _fuzz_files("world", n, seed, envs)


def fuzz_robots(n: int = 200, seed: int = 0, envs: bool = True) -> FuzzResult:
    """``n`` mutated robot files loaded (and, if they load, driven in the empty room)."""
    return _fuzz_files("robot", n, seed, envs)


def _sample_log(folder: Path) -> Path:
    """A real two-episode log of the empty room (RunRecorder)."""
    from omni_env.env import OmniNavEnv
    from omni_env.recorder import RunRecorder, list_logs

    env = RunRecorder(OmniNavEnv(WORLDS / "empty_room.xml"), folder / "logs")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.2, -0.2, 0.0]))
    env.close()
    return list_logs(folder / "logs")[0]


def _mutate_header(header: dict, rng: np.random.Generator) -> dict:
    h = json.loads(json.dumps(header))
    hostile = [None, [], {}, "", 0, -1, 1e308, float("nan"), True, "x", [[]], [["a", "b", []]],
               [["kind", "<u1", [10**9]]], [["kind", "O", []]], 10**30]
    def pick():  # a fresh copy: no object may end up inside itself
        return json.loads(json.dumps(hostile[int(rng.integers(0, len(hostile)))]))

    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 5))
        if op == 0:
            h["fields"] = pick()
        elif op == 1 and isinstance(h.get("fields"), list) and h["fields"]:
            i = int(rng.integers(0, len(h["fields"])))
            h["fields"][i] = pick()
        elif op == 2:
            h["record_size"] = pick()
        elif op == 3 and isinstance(h.get("robot"), dict):
            keys = list(h["robot"])
            key = keys[int(rng.integers(0, len(keys)))]
            h["robot"][key] = pick()
        else:
            h["format_version"] = pick()
    return h


def fuzz_logs(n: int = 200, seed: int = 0) -> FuzzResult:
    """``n`` logs with mutated headers (layout, record size, robot, version) or bytes, loaded."""
    from omni_env.errors import LogFormatError
    from omni_env.recorder import MAGIC, load_log

    rng = np.random.default_rng(seed)
    out = FuzzResult()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        raw = _sample_log(folder).read_bytes()
        line_end = raw.index(b"\n", len(MAGIC))
        header = json.loads(raw[len(MAGIC):line_end])
        body = raw[line_end + 1:]
        for k in range(n):
            if k % 4 == 3:  # raw byte damage anywhere
                b = bytearray(raw)
                for _ in range(int(rng.integers(1, 6))):
                    b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
                data = bytes(b)
            else:
                data = MAGIC + json.dumps(_mutate_header(header, rng)).encode() + b"\n" + body
            path = folder / f"case_{k:05d}.omnilog"
            path.write_bytes(data)
            try:
                log = load_log(path)
                log.frames()
                out.add("ok")
            except LogFormatError:
                out.add("rejected")
            except Exception as e:  # noqa: BLE001
                out.add("uncaught", path.name, e)
    return out


# -- datagrams on real UDP ---------------------------------------------------------------------

_CONTROL = struct.Struct("<4f4f4B4f")
_FLOATS = [math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38, 1e-45, 0.0, -0.0, 1.0, 25.0,
           1000.0]


def adversarial_datagrams(rng: np.random.Generator, n: int) -> list[bytes]:
    """``n`` datagrams: random bytes, hostile SimTwo controls and states, e-stop and vision
    datagrams, and some valid controls."""
    from omni_env.protocol import simtwo
    from omni_env.vision import VisionPose, pack_vision

    out = []
    for _ in range(n):
        kind = int(rng.integers(0, 8))
        if kind == 0:
            out.append(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes())
        elif kind in (1, 2):
            f = [float(rng.choice(_FLOATS)) if rng.random() < 0.5 else float(rng.normal(0, 30))
                 for _ in range(12)]
            out.append(_CONTROL.pack(*f[:8], *(int(v) for v in rng.integers(0, 256, 4)),
                                     *f[8:]))
        elif kind == 3:
            out.append(rng.integers(0, 256, 52, dtype=np.uint8).tobytes())
        elif kind == 4:
            out.append(rng.integers(0, 256, 96, dtype=np.uint8).tobytes())
        elif kind == 5:
            out.append(simtwo.pack_estop(bool(rng.random() < 0.5)) if rng.random() < 0.5 else
                       b"OSTP" + rng.integers(0, 256, 4, dtype=np.uint8).tobytes())
        elif kind == 6:
            out.append(pack_vision(VisionPose(int(rng.integers(0, 2**32)),
                                              float(rng.choice([1e300, math.nan, -1.0, 0.0])),
                                              float(rng.normal(0, 5)), float(rng.normal(0, 5)),
                                              float(rng.choice([math.nan, 0.0, 7.0])))))
        else:
            out.append(_CONTROL.pack(0, 0, 0, 0, *rng.normal(0, 5, 3), 0, 0, 0, 0, 0, 0, 0, 0,
                                     0))
    return out


def _blast(sock: socket.socket, intruder: socket.socket, dest, data: list[bytes],
           rng: np.random.Generator, pace: int = 20, sync: bool = False) -> tuple[int, int]:
    """Send ``data`` to ``dest`` from ``sock`` or (a third) the intruder; returns how many each.

    Every ``pace`` datagrams the sender lets the receiver catch up, so that its socket buffer
    never overflows (a datagram the kernel drops never reaches the code under test): with
    ``sync`` (a lockstep sim-server, which answers every valid control) by one zero control and
    its reply, in order behind everything sent before (counted among the client's); else by a
    short sleep.
    """
    n_client = n_intruder = 0
    for k, d in enumerate(data):
        s = intruder if rng.random() < 1 / 3 else sock
        try:
            s.sendto(d, dest)
        except OSError:
            continue
        if s is sock:
            n_client += 1
        else:
            n_intruder += 1
        if k % pace == pace - 1:
            if sync:
                n_client += _first_reply(sock, dest, timeout=30.0)
            else:
                time.sleep(0.002)
    return n_client, n_intruder


def _first_reply(sock: socket.socket, addr: tuple[str, int], timeout: float = 180.0) -> int:
    """Send zero controls to ``addr`` until its first reply (or ``timeout`` [s]), drain the
    replies; the number of controls sent."""
    deadline = time.monotonic() + timeout
    zero = _CONTROL.pack(*[0.0] * 8, 0, 0, 0, 0, *[0.0] * 4)
    sent = 0
    while time.monotonic() < deadline:
        sock.sendto(zero, addr)
        sent += 1
        ready, _, _ = select.select([sock], [], [], 2.0)
        if ready:
            time.sleep(0.02)  # the replies to the controls still queued
            while True:
                try:
                    sock.recv(4096)
                except BlockingIOError:
                    return sent
    raise TimeoutError(f"no reply from {addr} within {timeout:g} s")


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _counts(line: str) -> dict[str, int]:
    return {k.replace(" ", "_"): int(v) for v, k in re.findall(r"(\d+) ([a-z][a-z -]*?)(?=,|;|$)",
                                                                 line)}


def fuzz_sim_server(n: int = 20000, seed: int = 0) -> dict:
    """``n`` datagrams at a live ``sim-server`` (lockstep); its final counters."""
    rng = np.random.default_rng(seed)
    cmd = [sys.executable, "-m", "scripts.cli", "sim-server", "--world",
           str(WORLDS / "empty_room.xml"), "--port", "0", "--client-port", "0"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    port = int(line.split("127.0.0.1:")[1].split()[0])
    client, intruder = _udp(), _udp()
    client.setblocking(False)
    try:
        # the first valid sender is pinned: the client; its first state reply says the server
        # is stepping (a cold start may compile first), so no datagram is lost to a busy server
        first = _first_reply(client, ("127.0.0.1", port))
        sent = _blast(client, intruder, ("127.0.0.1", port), adversarial_datagrams(rng, n), rng,
                      sync=True)
        time.sleep(0.5)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        client.close()
        intruder.close()
        if proc.poll() is None:
            proc.kill()
    c = _counts(out.split("sim-server done: ")[-1])
    counted = (c.get("control_packets", 0) + c.get("bad_packets_ignored", 0)
               + c.get("rejected", 0) + c.get("foreign", 0))
    return {"sent": first + sum(sent), "from_intruder": sent[1], "alive": alive, "counted": counted,
            "counters": c}


def fuzz_gate(n: int = 20000, seed: int = 0) -> dict:
    """``n`` datagrams at a live ``gate`` (control port and vision port) against the robot
    emulator; its final counters."""
    rng = np.random.default_rng(seed)
    vport = _udp()
    vision_port = vport.getsockname()[1]
    vport.close()
    # the robot is its own device: its emulator in its own process (the blasting holds the GIL)
    emu = subprocess.Popen([sys.executable, "-m", "scripts.cli", "robot-emulator", "--world",
                            str(WORLDS / "empty_room.xml"), "--seed", str(seed)], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    device = emu.stdout.readline().strip()
    cmd = [sys.executable, "-m", "scripts.cli", "gate", "--port", device, "--udp-port", "0",
           "--client-port", "0", "--vision-port", str(vision_port), "--world",
           str(WORLDS / "empty_room.xml"), "--no-keys"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            text=True)
    line = proc.stdout.readline()
    port = int(line.rsplit(":", 1)[1])
    client, intruder = _udp(), _udp()
    client.setblocking(False)
    try:
        client.sendto(_CONTROL.pack(*[0.0] * 8, 0, 0, 0, 0, *[0.0] * 4), ("127.0.0.1", port))
        time.sleep(0.2)
        data = adversarial_datagrams(rng, n)
        to_vision = [d for k, d in enumerate(data) if k % 4 == 3]
        to_gate = [d for k, d in enumerate(data) if k % 4 != 3]
        sent = _blast(client, intruder, ("127.0.0.1", port), to_gate, rng)
        sent_v = _blast(client, intruder, ("127.0.0.1", vision_port), to_vision, rng)
        time.sleep(0.5)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        client.close()
        intruder.close()
        if proc.poll() is None:
            proc.kill()
        emu.send_signal(signal.SIGINT)
        try:
            emu.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            emu.kill()
    done = out.split("gate done: ")[-1]
    c = _counts(done)
    counted = (c.get("controls", 0) + c.get("bad_packets", 0) + c.get("rejected", 0)
               + c.get("foreign", 0) + c.get("e-stop_datagrams", 0))
    counted_v = c.get("vision_poses", 0) + c.get("vision_datagrams_refused", 0)
    return {"sent": 1 + sum(sent), "sent_vision": sum(sent_v), "alive": alive,
            "counted": counted, "counted_vision": counted_v, "counters": c,
            "estop_latched_at_exit": "E-STOP engaged" in out}


@dataclass
class Args:
    """Options of the safety fuzzer (figures for docs/benchmarks.md)."""

    worlds: int = 500
    robots: int = 200
    logs: int = 200
    datagrams: int = 20000
    seed: int = 0
    envs: bool = True
    """build and step an env on every file that loads"""


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="fuzz_safety")
    failures = 0
    for name, fn in (("worlds", lambda: fuzz_worlds(args.worlds, args.seed, args.envs)),
                     ("robot files", lambda: fuzz_robots(args.robots, args.seed, args.envs)),
                     ("log headers", lambda: fuzz_logs(args.logs, args.seed))):
        t0 = time.perf_counter()
        r = fn()
        print(r.line(name) + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
        for what, exc in r.uncaught[:10]:
            print(f"    {what}: {exc}")
        failures += len(r.uncaught)
    if args.datagrams:
        s = fuzz_sim_server(args.datagrams, args.seed)
        print(f"sim-server: {s['sent']} datagrams, alive {s['alive']}, counted {s['counted']} "
              f"({s['counters']})", flush=True)
        g = fuzz_gate(args.datagrams, args.seed)
        print(f"gate: {g['sent']} datagrams to the control port (counted {g['counted']}) and "
              f"{g['sent_vision']} to the vision port (counted {g['counted_vision']}), alive "
              f"{g['alive']} ({g['counters']})", flush=True)
        failures += (not s["alive"]) + (not g["alive"])
    return 1 if failures else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
