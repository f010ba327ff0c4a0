"""Robot files in the style of SimTwo's ``Omni3.xml`` (DESIGN section 3-4, docs/worlds.md).

``load_robot`` fills ``RobotParams`` from ``<robot>`` with ``<wheels>`` (``<tyre radius
centerdist>``, ``<encoder ppr>``, ``<motor tau max_speed max_accel loop_dt>``, ``<slip std>``, one
``<wheel><axis angle_deg/></wheel>`` per wheel), ``<body radius>``, ``<control period>`` and
``<sensors>`` with one ``<IRSharp>`` per sensor (``<pos x y>``, ``<rot_deg z>``, ``<noise var_k
var_d offset gain>``, our ``<adc vref bits samples>`` and ``<range min max>``) and our ``<pair left
right>`` tags. SimTwo's own tags that omni-nav does not model (``<solids>``, ``<shells>``,
``<gear>``, ...) are accepted and ignored; anything else is a ``WorldFormatError``.
"""

from __future__ import annotations

import math
from pathlib import Path

from .resources import find_file
from .robot import IRParams, RobotParams, WheelParams, default_sensors
from .world_xml import Node, Reader, fmt, fmt_deg, read_xml_file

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

ROBOT_DEF_TAGS = ["kind", "wheels", "body", "sensors", "control"]
ROBOT_DEF_IGNORED = {"solids", "shells", "articulations"}  # SimTwo parts not modelled
_WHEEL_PART_TAGS = ["tyre", "encoder", "motor", "slip"]
_WHEEL_IGNORED = {"omni", "gear", "friction", "controller", "color_rgb", "surface"}
_IR_TAGS = ["pos", "rot_deg", "noise", "adc", "range"]
_IR_IGNORED = {"beam", "color_rgb", "ID"}

# tag -> {attribute: WheelParams field}, plus SimTwo's attributes that are accepted and ignored
_WHEEL_ATTRS = {
    "tyre": ({"radius": "radius", "centerdist": "center_dist"}, {"mass", "width"}),
    "encoder": ({"ppr": "ppr"}, {"mean", "stdev"}),
    "motor": (
        {"tau": "motor_tau", "max_speed": "max_speed", "max_accel": "max_accel",
         "loop_dt": "loop_dt"},
        {"ri", "ki", "vmax", "imax", "active", "li"},
    ),
    "slip": ({"std": "slip_std"}, set()),
}
_OPTIONAL_ATTRS = {"motor"}  # SimTwo's <motor> carries none of ours: each attribute optional
_POSITIVE = {"radius", "center_dist", "ppr", "max_speed", "max_accel", "motor_tau", "loop_dt"}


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
    from .world_xml import parse_xml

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
    ``<sensors>``, ``<control>``), as found in a robot file or inline in a scene's ``<robot>``.
    Sections that are absent keep the defaults of ``omni_env.robot``."""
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
        body_radius = _positive(r, b, "radius")
    period = RobotParams.__dataclass_fields__["period"].default
    if groups["control"]:
        c = groups["control"][0]
        r.check_attrs(c, ["period"])
        period = _positive(r, c, "period")
    if groups["sensors"]:
        sensors, pairs = _sensors(groups["sensors"][0], r)
    else:
        sensors, pairs = default_sensors(), RobotParams().pairs
    return RobotParams(name=name, wheels=wheels, body_radius=body_radius, sensors=sensors,
                       pairs=pairs, period=period)


def _positive(r: Reader, node: Node, key: str) -> float:
    v = r.num(node, key)
    if v <= 0.0:
        raise r.error(node, f"{key}= of <{node.tag}> must be positive, got {v:g}")
    return v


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
                if fld == "ppr":
                    v = r.integer(part, key, lo=1)
                elif fld in _POSITIVE:
                    v = _positive(r, part, key)
                else:
                    v = r.num(part, key)
                    if v < 0:
                        raise r.error(part, f"{key}= of <{tag}> must be >= 0, got {v:g}")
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
    return WheelParams(**base)


def _sensors(node: Node, r: Reader) -> tuple[tuple[IRParams, ...], tuple[tuple[int, int], ...]]:
    r.check_attrs(node)
    kids = r.children(node, ["IRSharp", "pair"])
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
    vals: dict = {"x": r.num(pos, "x"), "y": r.num(pos, "y"), "angle": 0.0}
    if k["rot_deg"]:
        rot = k["rot_deg"][0]
        r.check_attrs(rot, ["x", "y", "z"])
        for axis in ("x", "y"):
            if abs(r.num(rot, axis, 0.0)) > 1e-9:
                raise r.error(rot, f"rot_deg {axis}= must be 0: sensor beams are horizontal")
        vals["angle"] = math.radians(r.num(rot, "z"))
    if k["noise"]:
        n = k["noise"][0]
        r.check_attrs(n, ["var_k", "var_d", "offset", "gain"])
        vals.update(var_k=r.num(n, "var_k"), var_d=r.num(n, "var_d"),
                    k1=r.num(n, "offset"), k2=_positive(r, n, "gain"))
        for key in ("var_k", "var_d"):
            if vals[key] < 0:
                raise r.error(n, f"{key}= of <noise> must be >= 0, got {vals[key]:g}")
    if k["adc"]:
        a = k["adc"][0]
        r.check_attrs(a, ["vref", "bits", "samples"])
        vals.update(vref=_positive(r, a, "vref"), adc_bits=r.integer(a, "bits", lo=1),
                    samples=r.integer(a, "samples", lo=1))
    if k["range"]:
        g = k["range"][0]
        r.check_attrs(g, ["min", "max"])
        lo, hi = _positive(r, g, "min"), _positive(r, g, "max")
        if hi <= lo:
            raise r.error(g, f"<range> needs min < max, got min={lo:g} max={hi:g}")
        vals.update(d_min=lo, d_max=hi)
    return IRParams(**vals)


# --- writing -------------------------------------------------------------------------------------


def robot_xml_lines(robot: RobotParams, indent: str = "  ") -> list[str]:
    """The definition tags of ``robot`` (``<wheels>``, ``<body>``, ``<control>``, ``<sensors>``)
    as lines, for a robot file or a scene's inline ``<robot>``."""
    w = robot.wheels
    i1, i2, i3 = indent, indent + "  ", indent + "    "
    out = [f"{i1}<wheels>",
           f'{i2}<tyre radius="{fmt(w.radius)}" centerdist="{fmt(w.center_dist)}"/>',
           f'{i2}<encoder ppr="{int(w.ppr)}"/>',
           (f'{i2}<motor tau="{fmt(w.motor_tau)}" max_speed="{fmt(w.max_speed)}" '
            f'max_accel="{fmt(w.max_accel)}" loop_dt="{fmt(w.loop_dt)}"/>'),
           f'{i2}<slip std="{fmt(w.slip_std)}"/>']
    out += [f'{i2}<wheel><axis angle_deg="{fmt_deg(a)}"/></wheel>' for a in w.angles]
    out += [f"{i1}</wheels>",
            f'{i1}<body radius="{fmt(robot.body_radius)}"/>',
            f'{i1}<control period="{fmt(robot.period)}"/>',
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
