"""Robot files in the style of SimTwo's ``Omni3.xml`` (DESIGN section 3-4, docs/worlds.md).

``load_robot`` fills ``RobotParams`` from ``<robot>`` with ``<wheels>`` (``<tyre radius
centerdist>``, ``<encoder ppr>``, ``<motor tau max_speed max_accel loop_dt>``, ``<slip std>``, one
``<wheel><axis angle_deg/></wheel>`` per wheel), ``<body radius>``, ``<control period>`` and
``<sensors>`` with one ``<IRSharp>`` per sensor (``<pos x y>``, ``<rot_deg z>``, ``<noise var_k
var_d offset gain>``, our ``<adc vref bits samples>`` and ``<range min max>``) and our ``<pair left
right>`` tags, and our ``<vision latency noise_xy noise_theta>`` (the hardware path's camera).
SimTwo's own tags that omni-nav does not model (``<solids>``, ``<shells>``, ``<gear>``, ...)
are accepted and ignored; anything else is a ``WorldFormatError``.

Every value is checked against the documented range of ``RANGES`` (docs/worlds.md, "Limits"),
so a robot file cannot make a step take seconds (``period / loop_dt`` at most ``MAX_SUBSTEPS``),
a reset allocate gigabytes (``samples``), the observation NaN (``slip std``, ``centerdist``) or
the kinematics singular (three wheel axes at least ``MIN_WHEEL_SPACING`` apart, a well-conditioned
wheel matrix).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .model.ir_sensor import FOLD_PEAK
from .model.kinematics import wheel_matrix_robot
from .resources import find_file
from .robot import IRParams, RobotParams, VisionParams, WheelParams, default_sensors
from .xmlio import Node, Reader, fmt, fmt_deg, parse_xml, read_xml_file

__all__ = [
    "ROBOT_DEF_IGNORED",
    "ROBOT_DEF_TAGS",
    "load_robot",
    "parse_robot",
    "robot_from_nodes",
    "robot_to_xml",
    "robot_xml_lines",
    "write_robot_xml",
]

ROBOT_DEF_TAGS = ["kind", "wheels", "body", "sensors", "control", "vision"]
ROBOT_DEF_IGNORED = {"solids", "shells", "articulations"}  # SimTwo parts not modelled
_WHEEL_PART_TAGS = ["tyre", "encoder", "motor", "gear", "slip"]
_WHEEL_IGNORED = {"omni", "friction", "controller", "color_rgb", "surface"}
_IR_TAGS = ["pos", "rot_deg", "noise", "adc", "range"]
_IR_IGNORED = {"beam", "color_rgb", "ID"}

# tag -> {attribute: WheelParams field}, plus SimTwo's attributes that are accepted and ignored
_WHEEL_ATTRS = {
    "tyre": ({"radius": "radius", "centerdist": "center_dist"}, {"mass", "width"}),
    "encoder": ({"ppr": "ppr"}, {"mean", "stdev"}),
    "motor": (
        {"tau": "motor_tau", "max_speed": "max_speed", "max_accel": "max_accel",
         "loop_dt": "loop_dt", "vmax": "supply_v", "ri": "motor_ri", "ki": "motor_ki",
         "inertia": "wheel_inertia"},
        {"imax", "active", "li"},
    ),
    "gear": ({"ratio": "gear_ratio"}, set()),
    "slip": ({"std": "slip_std"}, set()),
}
_OPTIONAL_ATTRS = {"motor"}  # SimTwo's <motor> carries some of ours: each attribute optional

# field -> (lo, hi, unit): the accepted range of every number of a robot file
RANGES = {
    "radius": (0.005, 0.5, "m"),  # wheel radius
    "center_dist": (0.01, 2.0, "m"),
    "ppr": (1, 1_000_000, "counts/rev"),
    "max_speed": (1e-3, 20.0, "m/s"),
    "max_accel": (1e-3, 1000.0, "m/s^2"),
    "motor_tau": (1e-4, 10.0, "s"),
    "loop_dt": (1e-4, 0.1, "s"),
    "slip_std": (0.0, 1.0, ""),
    "supply_v": (0.1, 100.0, "V"),  # motor supply (SimTwo's vmax)
    "motor_ri": (1e-3, 100.0, "ohm"),
    "motor_ki": (1e-4, 10.0, "N m/A"),
    "wheel_inertia": (1e-7, 1.0, "kg m^2"),
    "gear_ratio": (0.1, 1000.0, ""),
    "body_radius": (0.01, 2.0, "m"),
    "period": (1e-3, 1.0, "s"),
    "sensor_xy": (-2.0, 2.0, "m"),
    "var_k": (0.0, 1.0, "V^2"),
    "var_d": (0.0, 1.0, "V^2/m"),
    "offset": (-100.0, 100.0, "1/V"),
    "gain": (1e-3, 1000.0, "1/(V m)"),
    "vref": (0.1, 10.0, "V"),
    "bits": (1, 16, "bits"),
    "samples": (1, 1000, "samples"),
    "d_min": (1e-3, 10.0, "m"),
    "d_max": (1e-3, 10.0, "m"),
    # the global-vision camera (<vision>): a latency below VisionLimits.max_age (0.5 s), beyond
    # which the hardware env rejects every pose as too old
    "latency": (0.0, 0.4, "s"),
    "noise_xy": (0.0, 0.1, "m"),
    "noise_theta": (0.0, 0.5, "rad"),
}
MAX_SUBSTEPS = 1000  # speed-loop steps per control period (period / loop_dt)
MAX_SENSORS = 64
MAX_ADC_SUM = 0xFFFF  # samples * (2**bits - 1): the ADC sum travels as uint16 on the serial link
MIN_PAIR_SPACING = 1e-3  # [m] across the beams, between the two sensors of a pair
MIN_WHEEL_SPACING = math.radians(10.0)  # [rad] between any two wheel axes
MAX_WHEEL_COND = 100.0  # condition number of the wheel matrix (eq. 13)


def load_robot(path: str | Path, ref: tuple[Path | None, int | None] | None = None) -> RobotParams:
    """Robot parameters from a ``<robot>`` file.

    Args:
        path: the robot file.
        ref: (file, line) that referenced it, where a missing file is reported.

    Raises:
        WorldFormatError: anything wrong with the file, naming its line.
    """
    path = find_file(path)  # a path that exists, else a shipped robot of that name
    return _robot_from_root(read_xml_file(path, ref), Reader(path), path.stem)


def parse_robot(text: str, path: str | Path | None = None) -> RobotParams:
    """Robot parameters from the text of a ``<robot>`` file (``path`` only names it in errors)."""

    stem = Path(path).stem if path is not None else "robot"
    return _robot_from_root(parse_xml(text, path), Reader(path), stem)


def _robot_from_root(root: Node, r: Reader, stem: str) -> RobotParams:
    if root.tag != "robot":
        raise r.error(root, f"expected the root element <robot>, got <{root.tag}>")
    r.check_attrs(root, ["name"])
    kids = r.children(root, ["defines"] + ROBOT_DEF_TAGS, ROBOT_DEF_IGNORED)
    for d in kids.pop("defines"):
        r.read_defines(d)
    name = root.attrs.get("name")
    if name is None and kids["kind"]:
        name = r.text(kids["kind"][0], "value")
    nodes = [n for ns in kids.values() for n in ns]
    nodes.sort(key=lambda n: n.line)
    return robot_from_nodes(nodes, r, name=name or stem)


def robot_from_nodes(nodes: list[Node], r: Reader, name: str = "omni3") -> RobotParams:
    """Robot parameters from definition nodes (``<kind>``, ``<wheels>``, ``<body>``,
    ``<sensors>``, ``<control>``, ``<vision>``), as found in a robot file or inline in a scene's
    ``<robot>``. Sections that are absent keep the defaults of ``omni_env.robot``."""
    groups: dict[str, list[Node]] = {t: [] for t in ROBOT_DEF_TAGS}
    for n in nodes:
        if n.tag not in groups:
            raise r.error(n, f"unknown tag <{n.tag}> in <robot>: expected "
                             + ", ".join(f"<{t}>" for t in ROBOT_DEF_TAGS))
        if groups[n.tag]:
            raise r.error(n, f"duplicate <{n.tag}> in <robot> (first at line "
                             f"{groups[n.tag][0].line})")
        groups[n.tag].append(n)
    for k in groups["kind"]:
        r.check_attrs(k, ["value"])
    wheels = _wheels(groups["wheels"][0], r) if groups["wheels"] else WheelParams()
    body_radius = RobotParams.__dataclass_fields__["body_radius"].default
    if groups["body"]:
        b = groups["body"][0]
        r.check_attrs(b, ["radius"])
        body_radius = _ranged(r, b, "radius", "body_radius")
    period = RobotParams.__dataclass_fields__["period"].default
    control = groups["control"][0] if groups["control"] else None
    if control is not None:
        r.check_attrs(control, ["period"])
        period = _ranged(r, control, "period")
    substeps = period / wheels.loop_dt
    if not 1.0 - 1e-9 <= substeps <= MAX_SUBSTEPS or abs(substeps - round(substeps)) > 1e-9:
        where = control if control is not None else (groups["wheels"] or [None])[0]
        raise r.error(where, f"control period {period:g} s / speed loop loop_dt "
                             f"{wheels.loop_dt:g} s = {substeps:.6g} speed-loop steps per period: "
                             f"expected a whole number from 1 to {MAX_SUBSTEPS}")
    if groups["sensors"]:
        sensors, pairs = _sensors(groups["sensors"][0], r)
    else:
        sensors, pairs = default_sensors(), RobotParams().pairs
    vision = _vision(groups["vision"][0], r) if groups["vision"] else VisionParams()
    return RobotParams(name=name, wheels=wheels, body_radius=body_radius, sensors=sensors,
                       pairs=pairs, period=period, vision=vision)


def _vision(node: Node, r: Reader) -> VisionParams:
    """``<vision latency noise_xy noise_theta/>``: the camera's delay [s] and noise std [m, rad]."""
    keys = [f.name for f in dataclasses.fields(VisionParams)]
    r.check_attrs(node, keys)
    return VisionParams(**{k: _ranged(r, node, k) for k in keys})


def _ranged(r: Reader, node: Node, key: str, field: str | None = None) -> float:
    """Attribute ``key`` within ``RANGES[field or key]`` (a clear error naming the range)."""
    lo, hi, unit = RANGES[field or key]
    return r.bounded(node, key, lo, hi, unit=f" {unit}" if unit else "")


def _wheel_parts(node: Node, r: Reader, extra: list[str]) -> tuple[dict, dict[str, list[Node]]]:
    """WheelParams fields given by the <tyre>/<encoder>/<motor>/<slip> children of ``node``."""
    kids = r.children(node, extra + _WHEEL_PART_TAGS, _WHEEL_IGNORED, single=_WHEEL_PART_TAGS)
    values: dict = {}
    for tag in _WHEEL_PART_TAGS:
        for part in kids[tag]:
            attrs, ignored = _WHEEL_ATTRS[tag]
            r.check_attrs(part, attrs, ignored)
            for key, fld in attrs.items():
                if tag in _OPTIONAL_ATTRS and key not in part.attrs:
                    continue
                lo, hi, _ = RANGES[fld]
                v = r.integer(part, key, lo=lo, hi=hi) if fld == "ppr" else _ranged(
                    r, part, key, fld)
                values[fld] = v
    return values, kids


def _axis(r: Reader, node: Node) -> float:
    r.check_attrs(node, ["angle_deg", "angle"])
    key = "angle_deg" if "angle_deg" in node.attrs else "angle"  # SimTwo: angle, in degrees
    if key not in node.attrs:
        raise r.error(node, "<axis> needs the attribute angle_deg= (degrees)")
    return math.radians(r.num(node, key))


def _wheels(node: Node, r: Reader) -> WheelParams:
    r.check_attrs(node)
    base, kids = _wheel_parts(node, r, ["default", "wheel"])
    default_axis = None
    if len(kids["default"]) > 1:
        raise r.error(kids["default"][1], "duplicate <default> in <wheels>")
    for d in kids["default"]:
        r.check_attrs(d)
        vals, dk = _wheel_parts(d, r, ["axis"])
        base.update(vals)
        if dk["axis"]:
            default_axis = _axis(r, dk["axis"][0])
    per_wheel, angles = [], []
    for w in kids["wheel"]:
        r.check_attrs(w)
        vals, wk = _wheel_parts(w, r, ["axis"])
        if len(wk["axis"]) > 1:
            raise r.error(wk["axis"][1], "duplicate <axis> in <wheel>")
        if wk["axis"]:
            angles.append(_axis(r, wk["axis"][0]))
        elif default_axis is not None:
            angles.append(default_axis)
        else:
            raise r.error(w, "<wheel> needs <axis angle_deg=.../> (or one in <default>)")
        per_wheel.append((w, {**base, **vals}))
    if per_wheel:
        if len(per_wheel) != 3:
            raise r.error(node, f"expected 3 <wheel> tags (a three-wheel omni base), "
                                f"found {len(per_wheel)}")
        first = per_wheel[0][1]
        for w, vals in per_wheel[1:]:
            if vals != first:
                raise r.error(w, "this <wheel> differs from the first one: omni-nav models "
                                 "three identical wheels (only <axis> may differ)")
        base = first
        base["angles"] = tuple(angles)
        _check_wheel_axes(r, node, kids["wheel"], base)
    return WheelParams(**base)


def _check_wheel_axes(r: Reader, node: Node, wheels: list[Node], values: dict) -> None:
    """Three distinct, well-spread wheel axes: otherwise eq. 13 cannot be inverted."""
    a = values["angles"]
    for i in range(3):
        for j in range(i + 1, 3):
            gap = abs(math.remainder(a[i] - a[j], 2 * math.pi))
            if gap < MIN_WHEEL_SPACING:
                raise r.error(wheels[j], f"wheel axes {i} and {j} are {math.degrees(gap):.3g} deg "
                                         f"apart: expected at least "
                                         f"{math.degrees(MIN_WHEEL_SPACING):g} deg (the "
                                         f"kinematics would be singular)")
    L = values.get("center_dist", WheelParams().center_dist)
    cond = float(np.linalg.cond(wheel_matrix_robot(np.asarray(a), L)))
    if not cond <= MAX_WHEEL_COND:
        raise r.error(node, f"the wheel axes {[round(math.degrees(x), 3) for x in a]} deg give a "
                            f"wheel matrix of condition number {cond:.3g}: expected at most "
                            f"{MAX_WHEEL_COND:g} (axes spread around the body)")


def _sensors(node: Node, r: Reader) -> tuple[tuple[IRParams, ...], tuple[tuple[int, int], ...]]:
    r.check_attrs(node)
    kids = r.children(node, ["IRSharp", "pair"])
    if len(kids["IRSharp"]) > MAX_SENSORS:
        raise r.error(kids["IRSharp"][MAX_SENSORS], f"more than {MAX_SENSORS} <IRSharp> sensors")
    sensors = [_ir(s, r) for s in kids["IRSharp"]]
    pairs: list[tuple[int, int]] = []
    used: dict[int, int] = {}
    for p in kids["pair"]:
        r.check_attrs(p, ["left", "right"])
        left, right = r.integer(p, "left", lo=0), r.integer(p, "right", lo=0)
        for idx in (left, right):
            if idx >= len(sensors):
                raise r.error(p, f"<pair> sensor index {idx} out of range: there are "
                                 f"{len(sensors)} <IRSharp> sensors (numbered from 0)")
            if idx in used:
                raise r.error(p, f"sensor {idx} already belongs to the pair at line {used[idx]}")
        if left == right:
            raise r.error(p, "a <pair> needs two different sensors")
        a, b = sensors[left], sensors[right]
        if abs(math.remainder(a.angle - b.angle, 2 * math.pi)) > 1e-9:
            raise r.error(p, f"the beams of sensors {left} and {right} are not parallel "
                             f"({math.degrees(a.angle):g} and {math.degrees(b.angle):g} deg): "
                             f"a <pair> needs the same rot_deg z=")
        lateral = -math.sin(a.angle) * (a.x - b.x) + math.cos(a.angle) * (a.y - b.y)
        if abs(lateral) < MIN_PAIR_SPACING:
            raise r.error(p, f"sensors {left} and {right} are {abs(lateral) * 1000:.3g} mm apart "
                             f"across their beams: a <pair> needs at least "
                             f"{MIN_PAIR_SPACING * 1000:g} mm")
        used[left] = used[right] = p.line
        pairs.append((left, right))
    return tuple(sensors), tuple(pairs)


def _ir(node: Node, r: Reader) -> IRParams:
    r.check_attrs(node)
    k = r.children(node, _IR_TAGS, _IR_IGNORED, single=_IR_TAGS)
    if not k["pos"]:
        raise r.error(node, "<IRSharp> needs <pos x= y=/> (robot frame, m)")
    pos = k["pos"][0]
    r.check_attrs(pos, ["x", "y", "z"])
    vals: dict = {"x": _ranged(r, pos, "x", "sensor_xy"), "y": _ranged(r, pos, "y", "sensor_xy"),
                  "angle": 0.0}
    if k["rot_deg"]:
        rot = k["rot_deg"][0]
        r.check_attrs(rot, ["x", "y", "z"])
        for axis in ("x", "y"):
            if abs(r.num(rot, axis, 0.0)) > 1e-9:
                raise r.error(rot, f"rot_deg {axis}= must be 0: sensor beams are horizontal")
        vals["angle"] = math.radians(r.bounded(rot, "z", -3600.0, 3600.0, unit=" deg"))
    if k["noise"]:
        n = k["noise"][0]
        r.check_attrs(n, ["var_k", "var_d", "offset", "gain"])
        vals.update(var_k=_ranged(r, n, "var_k"), var_d=_ranged(r, n, "var_d"),
                    k1=_ranged(r, n, "offset"), k2=_ranged(r, n, "gain"))
    if k["adc"]:
        a = k["adc"][0]
        r.check_attrs(a, ["vref", "bits", "samples"])
        bits = r.integer(a, "bits", lo=RANGES["bits"][0], hi=RANGES["bits"][1])
        samples = r.integer(a, "samples", lo=RANGES["samples"][0], hi=RANGES["samples"][1])
        if samples * ((1 << bits) - 1) > MAX_ADC_SUM:
            raise r.error(a, f"samples={samples} x {bits}-bit ADC: the sum reaches "
                             f"{samples * ((1 << bits) - 1)}, more than the {MAX_ADC_SUM} a "
                             f"telemetry frame carries (uint16)")
        vals.update(vref=_ranged(r, a, "vref"), adc_bits=bits, samples=samples)
    if k["range"]:
        g = k["range"][0]
        r.check_attrs(g, ["min", "max"])
        lo, hi = _ranged(r, g, "min", "d_min"), _ranged(r, g, "max", "d_max")
        if hi <= lo:
            raise r.error(g, f"<range> needs min < max, got min={lo:g} max={hi:g}")
        vals.update(d_min=lo, d_max=hi)
    ir = IRParams(**vals)
    if ir.d_min <= FOLD_PEAK:
        raise r.error(k["range"][0] if k["range"] else node,
                      f"<range> min= {ir.d_min:g} m must exceed the sensor's fold-back peak "
                      f"{FOLD_PEAK:g} m (eq. 4)")
    if not ir.k2 * ir.d_min + ir.k1 > 0:
        raise r.error(k["noise"][0] if k["noise"] else node,
                      f"gain * min + offset = {ir.k2 * ir.d_min + ir.k1:g}: eq. 2 needs it "
                      f"positive over the range (a positive voltage)")
    return ir


# --- writing -------------------------------------------------------------------------------------


def robot_xml_lines(robot: RobotParams, indent: str = "  ") -> list[str]:
    """The definition tags of ``robot`` (``<wheels>``, ``<body>``, ``<control>``, ``<vision>``,
    ``<sensors>``) as lines, for a robot file or a scene's inline ``<robot>``."""
    w = robot.wheels
    i1, i2, i3 = indent, indent + "  ", indent + "    "
    out = [f"{i1}<wheels>",
           f'{i2}<tyre radius="{fmt(w.radius)}" centerdist="{fmt(w.center_dist)}"/>',
           f'{i2}<encoder ppr="{int(w.ppr)}"/>',
           (f'{i2}<motor tau="{fmt(w.motor_tau)}" max_speed="{fmt(w.max_speed)}" '
            f'max_accel="{fmt(w.max_accel)}" loop_dt="{fmt(w.loop_dt)}" '
            f'vmax="{fmt(w.supply_v)}" ri="{fmt(w.motor_ri)}" ki="{fmt(w.motor_ki)}" '
            f'inertia="{fmt(w.wheel_inertia)}"/>'),
           f'{i2}<gear ratio="{fmt(w.gear_ratio)}"/>',
           f'{i2}<slip std="{fmt(w.slip_std)}"/>']
    out += [f'{i2}<wheel><axis angle_deg="{fmt_deg(a)}"/></wheel>' for a in w.angles]
    out += [f"{i1}</wheels>",
            f'{i1}<body radius="{fmt(robot.body_radius)}"/>',
            f'{i1}<control period="{fmt(robot.period)}"/>',
            (f'{i1}<vision latency="{fmt(robot.vision.latency)}" '
             f'noise_xy="{fmt(robot.vision.noise_xy)}" '
             f'noise_theta="{fmt(robot.vision.noise_theta)}"/>'),
            f"{i1}<sensors>"]
    for s in robot.sensors:
        out += [f"{i2}<IRSharp>",
                f'{i3}<pos x="{fmt(s.x)}" y="{fmt(s.y)}"/>',
                f'{i3}<rot_deg z="{fmt_deg(s.angle)}"/>',
                (f'{i3}<noise var_k="{fmt(s.var_k)}" var_d="{fmt(s.var_d)}" '
                 f'offset="{fmt(s.k1)}" gain="{fmt(s.k2)}"/>'),
                f'{i3}<adc vref="{fmt(s.vref)}" bits="{s.adc_bits}" samples="{s.samples}"/>',
                f'{i3}<range min="{fmt(s.d_min)}" max="{fmt(s.d_max)}"/>',
                f"{i2}</IRSharp>"]
    out += [f'{i2}<pair left="{a}" right="{b}"/>' for a, b in robot.pairs]
    out.append(f"{i1}</sensors>")
    return out


def robot_to_xml(robot: RobotParams, comment: str | None = None) -> str:
    """The text of a robot file holding ``robot``; ``load_robot`` reads it back equal."""
    from xml.sax.saxutils import quoteattr

    out = ['<?xml version="1.0" encoding="utf-8"?>']
    if comment:
        out += [f"<!-- {line} -->" for line in comment.replace("--", "- -").splitlines()]
    out.append(f"<robot name={quoteattr(robot.name)}>")
    out += robot_xml_lines(robot, "  ")
    out.append("</robot>")
    return "\n".join(out) + "\n"


def write_robot_xml(robot: RobotParams, path: str | Path, comment: str | None = None) -> Path:
    """Write ``robot`` as a robot file; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(robot_to_xml(robot, comment).encode("utf-8"))
    return path
