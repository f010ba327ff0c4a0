"""XML reading with line numbers, and float formatting that reads back: the leaf of the loaders.

``parse_xml`` / ``read_xml_file`` turn a file into ``Node`` trees through expat (the parser
behind ``xml.etree``), which reports the line of every element; ``Reader`` reads attributes
(arithmetic expressions over ``<defines><const>`` names, ``omni_env.expr``) and raises
``WorldFormatError`` naming the file, the line and what was expected. SimTwo writes attributes
with no space between them (``<size x='2.88'y='0.012'/>``), which XML forbids;
``repair_attribute_spacing`` inserts the missing spaces first, changing no line. ``fmt`` and
``fmt_deg`` write numbers back. World files (``world_xml``) and robot files (``robot_xml``) both
read through this module, which imports neither. Files are untrusted: at most ``MAX_FILE_BYTES``
per file and ``MAX_ELEMENTS`` elements, no entity declarations, and a ``file=`` reference must
resolve (symlinks too) inside the folders the ``Reader`` is given (its file's own by default).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

from .errors import WorldFormatError
from .expr import ExprError, evaluate, is_name
from .safe_paths import inside

__all__ = ["MAX_COORD", "MAX_ELEMENTS", "MAX_FILE_BYTES", "Node", "Reader", "fmt", "fmt_deg",
           "parse_xml", "read_text", "read_xml_file", "repair_attribute_spacing"]

# Files are untrusted input (docs/worlds.md, "Limits")
MAX_FILE_BYTES = 8 * 1024 * 1024  # largest world, obstacles, robot or maze file
MAX_ELEMENTS = 200_000  # XML elements per file
MAX_COORD = 1000.0  # [m] |x|, |y|, |z| of any position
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
    count = [0]

    def start(tag: str, attrs: dict[str, str]) -> None:
        count[0] += 1
        if count[0] > MAX_ELEMENTS:
            raise WorldFormatError(path, parser.CurrentLineNumber,
                                   f"more than {MAX_ELEMENTS} XML elements: not a world file")
        node = Node(tag, dict(attrs), parser.CurrentLineNumber)
        if stack:
            stack[-1].children.append(node)
        else:
            root.append(node)
        stack.append(node)

    def end(tag: str) -> None:
        stack.pop()

    def entity(name, *_args) -> None:
        raise WorldFormatError(path, parser.CurrentLineNumber,
                               f"entity declaration {name!r}: entities are not allowed")

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.EntityDeclHandler = entity
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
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
    where = ref if ref is not None else (path, None)
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise WorldFormatError(where[0], where[1], f"cannot read file {str(path)!r}: "
                               f"{exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise WorldFormatError(where[0], where[1], f"file {str(path)!r} is larger than "
                               f"{MAX_FILE_BYTES // (1024 * 1024)} MB: not a world file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def read_xml_file(path: str | Path, ref: tuple[Path | None, int | None] | None = None) -> Node:
    """Parse the XML file ``path``; ``ref`` is where it was referenced from, for a missing file."""
    return parse_xml(read_text(path, ref), path)


class Reader:
    """Reads attributes and children of the nodes of one file, with its ``<defines>`` names."""

    def __init__(self, path: str | Path | None, names: dict[str, float] | None = None,
                 roots: tuple[Path, ...] | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.names: dict[str, float] = dict(names or {})
        # folders that file= references may resolve into (default: this file's folder)
        self.roots = (self.base,) if roots is None else roots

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

    def integer(self, node: Node, key: str, default=_REQUIRED, lo: int | None = None,
                hi: int | None = None) -> int:
        if key not in node.attrs and default is not _REQUIRED:
            return default
        v = self.num(node, key)
        if v != round(v):
            raise self.error(node, f"{key}= of <{node.tag}> must be an integer, got {v:g}")
        if lo is not None and v < lo:
            raise self.error(node, f"{key}= of <{node.tag}> must be >= {lo}, got {v:g}")
        if hi is not None and v > hi:
            raise self.error(node, f"{key}= of <{node.tag}> must be <= {hi}, got {v:g}")
        return round(v)

    def bounded(self, node: Node, key: str, lo: float, hi: float, default=_REQUIRED,
                unit: str = "") -> float:
        """Attribute ``key`` as a number in [lo, hi] (a clear error otherwise)."""
        v = self.num(node, key, default)
        if not lo <= v <= hi:
            raise self.error(node, f"{key}= of <{node.tag}> must be in [{lo:g}, {hi:g}]{unit}, "
                                   f"got {v:g}")
        return v

    def coord(self, node: Node, key: str, default=_REQUIRED) -> float:
        """A position coordinate [m], within +-MAX_COORD."""
        return self.bounded(node, key, -MAX_COORD, MAX_COORD, default, " m")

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
        if self.roots and not inside(path, self.roots):
            folders = ", ".join(str(r) for r in self.roots)
            raise self.error(node, f"file {rel!r} referenced by <{node.tag}> resolves outside "
                                   f"the world's folder ({folders}); the caller may allow more "
                                   f"folders (load_world(..., allow_dirs=[...]))")
        if not path.is_file():
            raise self.error(node, f"file {rel!r} referenced by <{node.tag}> not found "
                                   f"(looked for {path})")
        return path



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
