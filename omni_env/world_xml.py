"""World files: scenes in SimTwo's XML style (DESIGN section 3, docs/worlds.md).

``load_world`` reads a ``<scene>`` (or a micromouse maze text file, see ``omni_env.maze``) into a
``World``; ``write_world_xml`` writes one back. Every problem raises ``WorldFormatError`` naming the
file, the line and what was expected.

Parsing goes through expat (the parser behind ``xml.etree``), which reports the line of every
element. SimTwo writes attributes with no space between them (``<size x='2.88'y='0.012'/>``),
which XML forbids; ``repair_attribute_spacing`` inserts the missing spaces first, changing no line.
Attribute values are arithmetic expressions over ``<defines><const>`` names (``omni_env.expr``).

Files are untrusted input (docs/worlds.md, "Limits"): at most ``MAX_FILE_BYTES`` per file,
``MAX_ELEMENTS`` elements, ``MAX_BLOCKS`` blocks (the wall map costs time quadratic in them), no
entity declarations (no entity expansion), coordinates within ``MAX_COORD`` and block sizes in
[``MIN_SIZE``, ``MAX_SIZE``]; a ``file=`` reference must resolve (symlinks too) inside the folder of
the world file unless the caller allows more folders (``allow_dirs``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .errors import WorldFormatError
from .model.kinematics import wrap_angle
from .resources import find_file
from .robot import RobotParams, default_robot
from .wallmap import walls_from_blocks
from .world import Block, World, check_point
from .xmlio import (  # the XML reader (re-exported: world_xml has always offered it)
    MAX_COORD,
    MAX_ELEMENTS,
    MAX_FILE_BYTES,
    Node,
    Reader,
    fmt,
    fmt_deg,
    parse_xml,
    read_text,
    read_xml_file,
    repair_attribute_spacing,
)

__all__ = [
    "MAX_BLOCKS",
    "MAX_COORD",
    "MAX_ELEMENTS",
    "MAX_FILE_BYTES",
    "MAX_MAZE_CELLS",
    "MAX_SIZE",
    "MIN_SIZE",
    "Node",
    "Reader",
    "load_world",
    "parse_world",
    "parse_xml",
    "read_xml_file",
    "repair_attribute_spacing",
    "world_to_xml",
    "write_world_xml",
]

DEFAULT_BLOCK_HEIGHT = 0.15  # [m] z size of a block that gives none
MAX_BLOCKS = 5000  # blocks per world (the wall map takes ~0.5 s at 4000)
MAX_MAZE_CELLS = 10_000  # cells of a maze text (100 x 100: ~4500 blocks)
MIN_SIZE = 1e-4  # [m] smallest block size (0.1 mm)
MAX_SIZE = 1000.0  # [m] largest block size
MAZE_SUFFIXES = (".txt", ".maze")


# --- scenes --------------------------------------------------------------------------------------

_SCENE_TAGS = ["defines", "obstacles", "robot", "route", "goal"]
_SCENE_IGNORED = {"things", "track"}  # SimTwo: movable things and floor tracks, not walls
_CUBOID_TAGS = ["ID", "size", "pos", "rot_deg", "color_rgb", "imovable"]
_CUBOID_IGNORED = {"texture", "mass", "surface"}
_ROBOT_POSE_TAGS = ["pos", "rot_deg", "ID"]


def load_world(path: str | Path, robot: RobotParams | None = None,
               allow_dirs: Iterable[str | Path] = ()) -> World:
    """Load a world file: a ``<scene>`` XML file, or a micromouse maze text (``.txt``/``.maze``).

    Args:
        path: the file.
        robot: robot parameters that replace the file's robot (which is then not read); they also
            set the body radius of the wall checks.
        allow_dirs: folders besides the world's own that ``file=`` references may point into.

    Raises:
        WorldFormatError: anything wrong with the file, naming its line (limits: module
            docstring and docs/worlds.md).
    """
    path = find_file(path)  # a path that exists, else a shipped world of that name
    text = read_text(path)
    if path.suffix.lower() in MAZE_SUFFIXES:
        from .maze import parse_maze_text

        _check_maze_size(text, path)
        return parse_maze_text(text, path=path, robot=robot)
    return parse_world(text, path, robot=robot, allow_dirs=allow_dirs)


def _check_maze_size(text: str, path: Path) -> None:
    """Refuse a maze text of more than ``MAX_MAZE_CELLS`` cells before building its blocks (the
    size as the text's lines tell it: two lines per row of cells, four characters per cell)."""
    lines = [s for s in text.splitlines() if s.strip()]
    rows = max(len(lines) - 1, 0) // 2
    cols = max((len(s.rstrip()) for s in lines), default=0) // 4
    if rows * cols > MAX_MAZE_CELLS:
        raise WorldFormatError(path, 1, f"a maze of about {rows} x {cols} cells: at most "
                                        f"{MAX_MAZE_CELLS} cells (docs/worlds.md, Limits)")


def parse_world(
    text: str, path: str | Path | None = None, robot: RobotParams | None = None,
    allow_dirs: Iterable[str | Path] = (),
) -> World:
    """A World from the text of a ``<scene>`` file; ``path`` names it in errors and anchors the
    relative ``file=`` references (the current directory when None), which must resolve inside
    that folder or one of ``allow_dirs``."""
    from .robot_xml import ROBOT_DEF_IGNORED, ROBOT_DEF_TAGS, robot_from_nodes

    base = Path(path).parent if path is not None else Path.cwd()
    r = Reader(path, roots=(base, *(Path(d) for d in allow_dirs)))
    root = parse_xml(text, path)
    if root.tag != "scene":
        raise r.error(root, f"expected the root element <scene>, got <{root.tag}>")
    r.check_attrs(root, ["name"])
    kids = r.children(root, _SCENE_TAGS, _SCENE_IGNORED, single=["robot", "route", "goal"])
    for d in kids["defines"]:
        r.read_defines(d)

    blocks: list[Block] = []
    for obs in kids["obstacles"]:
        blocks.extend(_obstacles(obs, r))
        if len(blocks) > MAX_BLOCKS:
            raise r.error(obs, f"more than {MAX_BLOCKS} blocks: the limit of a world "
                               f"(docs/worlds.md, Limits)")
    if not blocks:
        raise r.error(root, "expected at least one <cuboid> block in <obstacles>")

    if not kids["robot"]:
        raise r.error(root, "expected a <robot> with the start pose <pos x= y=/>")
    rnode = kids["robot"][0]
    r.check_attrs(rnode, ["file"])
    rk = r.children(rnode, _ROBOT_POSE_TAGS + ROBOT_DEF_TAGS, ROBOT_DEF_IGNORED,
                    single=_ROBOT_POSE_TAGS + ROBOT_DEF_TAGS)
    if not rk["pos"]:
        raise r.error(rnode, "<robot> needs a start position <pos x= y=/>")
    pos = rk["pos"][0]
    r.check_attrs(pos, ["x", "y", "z"])
    sx, sy = r.coord(pos, "x"), r.coord(pos, "y")
    heading = 0.0
    if rk["rot_deg"]:
        rot = rk["rot_deg"][0]
        r.check_attrs(rot, ["x", "y", "z"])
        _no_tilt(r, rot)
        heading = wrap_angle(math.radians(r.num(rot, "z", 0.0)))
    for idn in rk["ID"]:
        r.check_attrs(idn, ["name", "value"])
    if robot is None:  # a robot handed in replaces the file's, which is then not read
        robot = _scene_robot(rnode, rk, r, robot_from_nodes)

    route_pts, route_lines = [], []
    for rt in kids["route"]:
        r.check_attrs(rt)
        for wp in r.children(rt, ["waypoint"])["waypoint"]:
            r.check_attrs(wp, ["x", "y"])
            route_pts.append((r.coord(wp, "x"), r.coord(wp, "y")))
            route_lines.append(wp.line)
    goal = None
    if kids["goal"]:
        g = kids["goal"][0]
        r.check_attrs(g, ["x", "y"])
        goal = (r.coord(g, "x"), r.coord(g, "y"))

    boxes = np.array([(b.xmin, b.ymin, b.xmax, b.ymax) for b in blocks])
    check_point(r.path, pos.line, (sx, sy), "start pose", robot.body_radius, boxes)
    for p, line in zip(route_pts, route_lines):
        check_point(r.path, line, p, "waypoint", robot.body_radius, boxes)
    if goal is not None:
        check_point(r.path, kids["goal"][0].line, goal, "goal", robot.body_radius, boxes)

    name = root.attrs.get("name") or (Path(path).stem if path is not None else "world")
    return World(
        name=name,
        blocks=tuple(blocks),
        walls=walls_from_blocks(blocks),
        robot=robot,
        start=np.array([sx, sy, heading]),
        route=np.array(route_pts, dtype=np.float64).reshape(-1, 2),
        goal=None if goal is None else np.array(goal),
        source=None if path is None else Path(path),
    )


def _scene_robot(rnode: Node, rk: dict[str, list[Node]], r: Reader, robot_from_nodes):
    """The robot of a scene: ``<robot file=...>``, SimTwo's ``<body file=...>``, the definition
    inline, or the default robot when none of these is given."""
    from .robot_xml import load_robot

    body_file = [b for b in rk["body"] if "file" in b.attrs]
    inline = [n for t, ns in rk.items() if t not in ("pos", "rot_deg", "ID") for n in ns
              if not (t == "body" and "file" in n.attrs)]
    refs = ([rnode] if "file" in rnode.attrs else []) + body_file
    if len(refs) > 1:
        raise r.error(refs[1], "the robot is given twice: use <robot file=...> or <body file=...>")
    if refs and inline:
        raise r.error(inline[0], f"<{inline[0].tag}> given inline while the robot comes from "
                                 f"file={refs[0].attrs['file']!r}: use one or the other")
    if refs:
        if refs[0] is not rnode:
            r.check_attrs(refs[0], ["file"])
        return load_robot(r.resolve(refs[0]), ref=(r.path, refs[0].line))
    if inline:
        name = next((r.text(k, "value") for k in rk.get("kind", [])), "omni3")
        return robot_from_nodes(inline, r, name=name)
    return default_robot()


def _obstacles(node: Node, r: Reader, nested: bool = False) -> list[Block]:
    r.check_attrs(node, ["file"])
    kids = r.children(node, ["defines", "cuboid"])
    if "file" in node.attrs:
        if nested:
            raise r.error(node, "an obstacles file cannot refer to another one (file=)")
        if kids["cuboid"] or kids["defines"]:
            raise r.error(node, "<obstacles file=...> must be empty: give the blocks either "
                                "inline or in the file")
        sub_path = r.resolve(node)
        sub_root = read_xml_file(sub_path, (r.path, node.line))
        sub = Reader(sub_path, r.names, r.roots)
        if sub_root.tag != "obstacles":
            raise sub.error(sub_root, f"expected the root element <obstacles>, got "
                                      f"<{sub_root.tag}>")
        return _obstacles(sub_root, sub, nested=True)
    if not kids["cuboid"] and not nested:
        raise r.error(node, "<obstacles> needs file= or <cuboid> blocks")
    for d in kids["defines"]:
        r.read_defines(d)
    if len(kids["cuboid"]) > MAX_BLOCKS:
        raise r.error(kids["cuboid"][MAX_BLOCKS], f"more than {MAX_BLOCKS} blocks: the limit of "
                                                  f"a world (docs/worlds.md, Limits)")
    return [_cuboid(c, r) for c in kids["cuboid"]]


def _no_tilt(r: Reader, rot: Node) -> None:
    for axis in ("x", "y"):
        if abs(r.num(rot, axis, 0.0)) > 1e-9:
            raise r.error(rot, f"rot_deg {axis}= must be 0: only rotations about z are supported")


def _cuboid(node: Node, r: Reader) -> Block:
    r.check_attrs(node)
    k = r.children(node, _CUBOID_TAGS, _CUBOID_IGNORED, single=_CUBOID_TAGS)
    if not k["size"]:
        raise r.error(node, "<cuboid> needs <size x= y= z=/>")
    if not k["pos"]:
        raise r.error(node, "<cuboid> needs <pos x= y= z=/> (the block's centre)")
    size, pos = k["size"][0], k["pos"][0]
    r.check_attrs(size, ["x", "y", "z"])
    r.check_attrs(pos, ["x", "y", "z"])
    sx, sy = r.num(size, "x"), r.num(size, "y")
    sz = r.num(size, "z", DEFAULT_BLOCK_HEIGHT)
    for axis, v in (("x", sx), ("y", sy), ("z", sz)):
        if v <= 0.0:
            raise r.error(size, f"block size {axis}= must be positive, got {v:g}")
        if not MIN_SIZE <= v <= MAX_SIZE:
            raise r.error(size, f"block size {axis}= must be in [{MIN_SIZE:g}, {MAX_SIZE:g}] m, "
                                f"got {v:g}")
    cx, cy = r.coord(pos, "x"), r.coord(pos, "y")
    cz = r.coord(pos, "z", sz / 2)
    if k["rot_deg"]:
        rot = k["rot_deg"][0]
        r.check_attrs(rot, ["x", "y", "z"])
        _no_tilt(r, rot)
        rz = r.num(rot, "z", 0.0)
        quarter = rz / 90.0
        if abs(quarter - round(quarter)) > 1e-9:
            raise r.error(rot, f"rot_deg z= must be a multiple of 90 degrees (walls are "
                               f"axis-aligned), got {rz:g}")
        if round(quarter) % 2:
            sx, sy = sy, sx
    color = None
    if k["color_rgb"]:
        c = k["color_rgb"][0]
        r.check_attrs(c, ["r", "g", "b"])
        color = tuple(r.integer(c, ch) for ch in ("r", "g", "b"))
        if not all(0 <= v <= 255 for v in color):
            raise r.error(c, f"color_rgb values must be 0..255, got {color}")
    ident = None
    if k["ID"]:
        i = k["ID"][0]
        r.check_attrs(i, ["value", "name"])
        ident = i.attrs.get("value", i.attrs.get("name"))
    for im in k["imovable"]:
        r.check_attrs(im)
    return Block(cx=cx, cy=cy, sx=sx, sy=sy, cz=cz, sz=sz, color=color, id=ident, line=node.line)


# --- writing -------------------------------------------------------------------------------------


def world_to_xml(world: World, comment: str | None = None) -> str:
    """The ``<scene>`` text of ``world``: blocks inline, the robot inline unless it is the default
    one, start pose, route and goal. Deterministic, so equal worlds give equal bytes."""
    from .robot_xml import robot_xml_lines

    out = ['<?xml version="1.0" encoding="utf-8"?>']
    if comment:
        out.append(f"<!-- {comment.replace('--', '- -')} -->")
    out.append(f"<scene name={quoteattr(world.name)}>")
    out.append("  <obstacles>")
    for b in world.blocks:
        parts = []
        if b.id is not None:
            parts.append(f"<ID value={quoteattr(str(b.id))}/>")
        parts.append(f'<size x="{fmt(b.sx)}" y="{fmt(b.sy)}" z="{fmt(b.sz)}"/>')
        parts.append(f'<pos x="{fmt(b.cx)}" y="{fmt(b.cy)}" z="{fmt(b.cz)}"/>')
        if b.color is not None:
            r, g, bl = b.color
            parts.append(f'<color_rgb r="{int(r)}" g="{int(g)}" b="{int(bl)}"/>')
        out.append(f"    <cuboid>{''.join(parts)}</cuboid>")
    out.append("  </obstacles>")
    x, y, th = (float(v) for v in world.start)
    out.append("  <robot>")
    out.append(f'    <pos x="{fmt(x)}" y="{fmt(y)}"/>')
    out.append(f'    <rot_deg z="{fmt_deg(th)}"/>')
    if world.robot != default_robot():
        out.append(f"    <kind value={quoteattr(world.robot.name)}/>")
        out.extend(robot_xml_lines(world.robot, indent="    "))
    out.append("  </robot>")
    if len(world.route):
        out.append("  <route>")
        for wx, wy in world.route:
            out.append(f'    <waypoint x="{fmt(wx)}" y="{fmt(wy)}"/>')
        out.append("  </route>")
    if world.goal is not None:
        out.append(f'  <goal x="{fmt(world.goal[0])}" y="{fmt(world.goal[1])}"/>')
    out.append("</scene>")
    return "\n".join(out) + "\n"


def write_world_xml(world: World, path: str | Path, comment: str | None = None) -> Path:
    """Write ``world`` as a ``<scene>`` file (UTF-8, LF line ends); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(world_to_xml(world, comment).encode("utf-8"))
    return path
