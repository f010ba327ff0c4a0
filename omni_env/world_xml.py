"""World files: scenes in SimTwo's XML style (DESIGN section 3, docs/worlds.md).

``load_world`` reads a ``<scene>`` (or a micromouse maze text file, see ``omni_env.maze``) into a
``World``; ``write_world_xml`` writes one back. Every problem raises ``WorldFormatError`` naming the
file, the line and what was expected.

Parsing goes through expat (the parser behind ``xml.etree``), which reports the line of every
element. SimTwo writes attributes with no space between them (``<size x='2.88'y='0.012'/>``),
which XML forbids; ``repair_attribute_spacing`` inserts the missing spaces first, changing no line.
Attribute values are arithmetic expressions over ``<defines><const>`` names (``omni_env.expr``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat
from xml.sax.saxutils import quoteattr

import numpy as np

from .errors import WorldFormatError
from .expr import ExprError, evaluate, is_name
from .resources import find_file
from .robot import RobotParams, default_robot
from .wallmap import walls_from_blocks
from .world import Block, World

__all__ = [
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
MAZE_SUFFIXES = (".txt", ".maze")
_REQUIRED = object()


# --- XML reading with line numbers ---------------------------------------------------------------


@dataclass
class Node:
    """One XML element: tag, attributes, 1-based line of its start tag, children in order."""

    tag: str
    attrs: dict[str, str]
    line: int
    children: list[Node] = field(default_factory=list)


def repair_attribute_spacing(text: str) -> str:
    """Insert a space where an attribute value's closing quote is directly followed by the next
    attribute name (SimTwo's ``x='2.88'y='0.012'``). Only start tags are touched (not comments,
    CDATA, processing instructions or text) and no newline is added or removed, so line numbers
    stay those of the original file."""
    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        j = text.find("<", i)
        if j < 0:
            out.append(text[i:])
            break
        out.append(text[i:j])
        for opener, closer in (("<!--", "-->"), ("<![CDATA[", "]]>"), ("<?", "?>"), ("<!", ">")):
            if text.startswith(opener, j):
                k = text.find(closer, j + len(opener))
                k = n if k < 0 else k + len(closer)
                out.append(text[j:k])
                i = k
                break
        else:
            k, quote = j + 1, None
            buf = ["<"]
            while k < n:
                ch = text[k]
                if quote is not None:
                    buf.append(ch)
                    if ch == quote:
                        quote = None
                        if k + 1 < n and (text[k + 1].isalpha() or text[k + 1] in "_:"):
                            buf.append(" ")
                elif ch in "\"'":
                    quote = ch
                    buf.append(ch)
                elif ch == ">":
                    buf.append(ch)
                    k += 1
                    break
                elif ch == "<":  # malformed: leave it to expat to report
                    break
                else:
                    buf.append(ch)
                k += 1
            out.append("".join(buf))
            i = k
    return "".join(out)


def parse_xml(text: str, path: str | Path | None = None) -> Node:
    """The element tree of ``text`` (after ``repair_attribute_spacing``), with line numbers.

    Raises:
        WorldFormatError: malformed XML, at the line expat reports.
    """
    parser = expat.ParserCreate(encoding="utf-8")
    stack: list[Node] = []
    root: list[Node] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        node = Node(tag, dict(attrs), parser.CurrentLineNumber)
        if stack:
            stack[-1].children.append(node)
        else:
            root.append(node)
        stack.append(node)

    def end(tag: str) -> None:
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(repair_attribute_spacing(text).encode("utf-8"), True)
    except expat.ExpatError as exc:
        raise WorldFormatError(
            path, exc.lineno, f"malformed XML: {expat.ErrorString(exc.code)} (column {exc.offset})"
        ) from None
    if not root:
        raise WorldFormatError(path, 1, "malformed XML: no root element")
    return root[0]


def read_text(path: str | Path, ref: tuple[Path | None, int | None] | None = None) -> str:
    """Text of ``path`` (UTF-8, falling back to Latin-1 as SimTwo's Windows files may be).
    A missing file is reported at ``ref`` (file, line) when given, else against the file itself."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        where = ref if ref is not None else (path, None)
        raise WorldFormatError(where[0], where[1], f"cannot read file {str(path)!r}: "
                               f"{exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def read_xml_file(path: str | Path, ref: tuple[Path | None, int | None] | None = None) -> Node:
    """Parse the XML file ``path``; ``ref`` is where it was referenced from, for a missing file."""
    return parse_xml(read_text(path, ref), path)


class Reader:
    """Reads attributes and children of the nodes of one file, with its ``<defines>`` names."""

    def __init__(self, path: str | Path | None, names: dict[str, float] | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.names: dict[str, float] = dict(names or {})

    @property
    def base(self) -> Path:
        """Directory that relative ``file=`` paths start from."""
        return self.path.parent if self.path is not None else Path.cwd()

    def error(self, node: Node | int | None, what: str) -> WorldFormatError:
        line = node.line if isinstance(node, Node) else node
        return WorldFormatError(self.path, line, what)

    def check_attrs(
        self, node: Node, allowed: Iterable[str] = (), ignored: Iterable[str] = ()
    ) -> None:
        """Unknown attributes are errors; ``ignored`` ones (SimTwo's, unused here) pass."""
        allowed, ignored = set(allowed), set(ignored)
        for key in node.attrs:
            if key not in allowed and key not in ignored:
                expected = ", ".join(f"{a}=" for a in sorted(allowed)) or "no attributes"
                raise self.error(node, f"unknown attribute {key}= on <{node.tag}>: "
                                       f"expected {expected}")

    def children(
        self,
        node: Node,
        allowed: Iterable[str],
        ignored: Iterable[str] = (),
        single: Iterable[str] = (),
    ) -> dict[str, list[Node]]:
        """Children of ``node`` grouped by tag. Unknown tags are errors, ``ignored`` tags (SimTwo's,
        unused here) are dropped, tags in ``single`` may appear at most once."""
        allowed, ignored, single = list(allowed), set(ignored), set(single)
        groups: dict[str, list[Node]] = {t: [] for t in allowed}
        for child in node.children:
            if child.tag in groups:
                if child.tag in single and groups[child.tag]:
                    first = groups[child.tag][0].line
                    raise self.error(child, f"duplicate <{child.tag}> in <{node.tag}> "
                                            f"(first at line {first})")
                groups[child.tag].append(child)
            elif child.tag not in ignored:
                expected = ", ".join(f"<{t}>" for t in allowed) or "no children"
                raise self.error(child, f"unknown tag <{child.tag}> in <{node.tag}>: "
                                        f"expected {expected}")
        return groups

    def text(self, node: Node, key: str, default=_REQUIRED) -> str:
        if key not in node.attrs:
            if default is _REQUIRED:
                raise self.error(node, f"<{node.tag}> needs the attribute {key}=")
            return default
        return node.attrs[key]

    def num(self, node: Node, key: str, default=_REQUIRED) -> float:
        """Attribute ``key`` evaluated as an expression over the defined names."""
        if key not in node.attrs:
            if default is _REQUIRED:
                raise self.error(node, f"<{node.tag}> needs the numeric attribute {key}=")
            return default
        try:
            return evaluate(node.attrs[key], self.names)
        except ExprError as exc:
            raise self.error(node, f"{key}= of <{node.tag}>: {exc}") from None

    def integer(self, node: Node, key: str, default=_REQUIRED, lo: int | None = None) -> int:
        if key not in node.attrs and default is not _REQUIRED:
            return default
        v = self.num(node, key)
        if v != round(v):
            raise self.error(node, f"{key}= of <{node.tag}> must be an integer, got {v:g}")
        if lo is not None and v < lo:
            raise self.error(node, f"{key}= of <{node.tag}> must be >= {lo}, got {v:g}")
        return round(v)

    def read_defines(self, node: Node) -> None:
        """Add the ``<const name value>`` entries of a ``<defines>`` node, in document order (a
        value may use the names defined before it)."""
        self.check_attrs(node)
        for const in self.children(node, ["const"])["const"]:
            self.check_attrs(const, ["name", "value"])
            name = self.text(const, "name")
            if not is_name(name):
                raise self.error(const, f"<const name={name!r}> is not a valid name "
                                        f"(letters, digits and _, not starting with a digit)")
            self.names[name] = self.num(const, "value")

    def resolve(self, node: Node, key: str = "file") -> Path:
        """The existing file named by attribute ``key``, relative to this file's directory."""
        rel = self.text(node, key).strip()
        if not rel:
            raise self.error(node, f"{key}= of <{node.tag}> is empty: expected a file name")
        path = Path(rel)
        if not path.is_absolute():
            path = self.base / path
        if not path.is_file():
            raise self.error(node, f"file {rel!r} referenced by <{node.tag}> not found "
                                   f"(looked for {path})")
        return path


# --- scenes --------------------------------------------------------------------------------------

_SCENE_TAGS = ["defines", "obstacles", "robot", "route", "goal"]
_SCENE_IGNORED = {"things", "track"}  # SimTwo: movable things and floor tracks, not walls
_CUBOID_TAGS = ["ID", "size", "pos", "rot_deg", "color_rgb", "imovable"]
_CUBOID_IGNORED = {"texture", "mass", "surface"}
_ROBOT_POSE_TAGS = ["pos", "rot_deg", "ID"]


def load_world(path: str | Path, robot: RobotParams | None = None) -> World:
    """Load a world file: a ``<scene>`` XML file, or a micromouse maze text (``.txt``/``.maze``).

    Args:
        path: the file.
        robot: robot parameters that replace the file's robot (which is then not read); they also
            set the body radius of the wall checks.

    Raises:
        WorldFormatError: anything wrong with the file, naming its line.
    """
    path = find_file(path)  # a path that exists, else a shipped world of that name
    text = read_text(path)
    if path.suffix.lower() in MAZE_SUFFIXES:
        from .maze import parse_maze_text

        return parse_maze_text(text, path=path, robot=robot)
    return parse_world(text, path, robot=robot)


def parse_world(
    text: str, path: str | Path | None = None, robot: RobotParams | None = None
) -> World:
    """A World from the text of a ``<scene>`` file; ``path`` names it in errors and anchors the
    relative ``file=`` references (the current directory when None)."""
    from .robot_xml import ROBOT_DEF_IGNORED, ROBOT_DEF_TAGS, robot_from_nodes

    r = Reader(path)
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
    sx, sy = r.num(pos, "x"), r.num(pos, "y")
    heading = 0.0
    if rk["rot_deg"]:
        rot = rk["rot_deg"][0]
        r.check_attrs(rot, ["x", "y", "z"])
        _no_tilt(r, rot)
        heading = _wrap(math.radians(r.num(rot, "z", 0.0)))
    for idn in rk["ID"]:
        r.check_attrs(idn, ["name", "value"])
    if robot is None:  # a robot handed in replaces the file's, which is then not read
        robot = _scene_robot(rnode, rk, r, robot_from_nodes)

    route_pts, route_lines = [], []
    for rt in kids["route"]:
        r.check_attrs(rt)
        for wp in r.children(rt, ["waypoint"])["waypoint"]:
            r.check_attrs(wp, ["x", "y"])
            route_pts.append((r.num(wp, "x"), r.num(wp, "y")))
            route_lines.append(wp.line)
    goal = None
    if kids["goal"]:
        g = kids["goal"][0]
        r.check_attrs(g, ["x", "y"])
        goal = (r.num(g, "x"), r.num(g, "y"))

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
        sub_root = read_xml_file(sub_path)
        sub = Reader(sub_path, r.names)
        if sub_root.tag != "obstacles":
            raise sub.error(sub_root, f"expected the root element <obstacles>, got "
                                      f"<{sub_root.tag}>")
        return _obstacles(sub_root, sub, nested=True)
    if not kids["cuboid"] and not nested:
        raise r.error(node, "<obstacles> needs file= or <cuboid> blocks")
    for d in kids["defines"]:
        r.read_defines(d)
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
    cx, cy = r.num(pos, "x"), r.num(pos, "y")
    cz = r.num(pos, "z", sz / 2)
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


def check_point(
    path: Path | None,
    line: int | None,
    xy: tuple[float, float],
    what: str,
    radius: float,
    boxes: np.ndarray,
) -> None:
    """Raise WorldFormatError if ``xy`` lies outside the blocks' bounding box, or closer than
    ``radius`` [m] to a block (``boxes`` rows ``(xmin, ymin, xmax, ymax)``)."""
    x, y = float(xy[0]), float(xy[1])
    x0, y0 = boxes[:, 0].min(), boxes[:, 1].min()
    x1, y1 = boxes[:, 2].max(), boxes[:, 3].max()
    if not (x0 < x < x1 and y0 < y < y1):
        raise WorldFormatError(
            path, line, f"{what} ({x:g}, {y:g}) is outside the arena: the blocks span "
                        f"x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}]"
        )
    dx = np.maximum(np.maximum(boxes[:, 0] - x, x - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - y, y - boxes[:, 3]), 0.0)
    clearance = float(np.min(np.hypot(dx, dy)))
    if clearance < radius - 1e-12:
        raise WorldFormatError(
            path, line, f"{what} ({x:g}, {y:g}) is inside a wall: {clearance:.3f} m from the "
                        f"nearest block, expected at least the robot body radius {radius:g} m"
        )


def _wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi], unchanged when already inside [rad]."""
    if -math.pi < a <= math.pi:
        return a
    a = math.fmod(a + math.pi, 2 * math.pi)
    a = a + 2 * math.pi if a <= 0 else a
    return a - math.pi


# --- writing -------------------------------------------------------------------------------------


def fmt(v: float) -> str:
    """Shortest text that reads back as the same float ("0", "2", "0.19", "1e-05")."""
    v = float(v)
    if v == 0.0:
        return "0"
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(v)


def fmt_deg(a: float) -> str:
    """Degrees text of the angle ``a`` [rad] that reads back (via math.radians) as ``a``,
    as short as possible ("90" rather than "90.00000000000001")."""
    d = round(math.degrees(a), 9)
    if math.radians(d) == a:
        return fmt(d)
    return repr(math.degrees(a))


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
