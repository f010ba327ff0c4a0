"""Safe arithmetic for XML attribute values, as SimTwo allows (``borderline_y/2``, ``-w + 0.01``).

Grammar: numbers (``2``, ``0.5``, ``.5``, ``1e-3``), names bound by ``<defines><const>``, the binary
operators ``+ - * /``, unary ``-`` and ``+``, and parentheses. The text is parsed with ``ast`` and
only those nodes are walked; nothing is ever passed to ``eval``.
"""

from __future__ import annotations

import ast
import math
import operator
import re
from collections.abc import Mapping

__all__ = ["ExprError", "evaluate", "is_name"]

MAX_LENGTH = 1000  # [chars] longer attribute values are refused

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NAME = re.compile(r"[A-Za-z_][A-Za-z_0-9]*")
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: None}
_SYMBOL = {ast.Pow: "**", ast.Mod: "%", ast.FloorDiv: "//", ast.BitXor: "^", ast.BitAnd: "&",
           ast.BitOr: "|", ast.LShift: "<<", ast.RShift: ">>", ast.MatMult: "@"}


class ExprError(ValueError):
    """An attribute value that is not a valid arithmetic expression over the defined names."""


def is_name(text: str) -> bool:
    """True if ``text`` can be bound by ``<const name=...>`` (a Python-style identifier)."""
    return _NAME.fullmatch(text) is not None


def evaluate(text: str, names: Mapping[str, float] | None = None) -> float:
    """Value of the expression ``text`` with ``names`` bound, as a finite float.

    Raises:
        ExprError: empty or over-long text, a syntax error, an operator or construct outside the
            grammar (naming it), an undefined name (naming it and the defined ones), a division by
            zero, or a non-finite result.
    """
    names = {} if names is None else names
    src = text.strip()
    if not src:
        raise ExprError("expected a number or expression, got an empty value")
    if len(src) > MAX_LENGTH:
        raise ExprError(f"expression longer than {MAX_LENGTH} characters")
    if _NUMBER.fullmatch(src):
        try:
            value = float(src)
        except OverflowError:
            raise ExprError(f"number too large: {text[:40]!r}") from None
    else:
        try:
            tree = ast.parse(src, mode="eval")
        except SyntaxError as exc:
            col = f" at column {exc.offset}" if exc.offset else ""
            raise ExprError(f"expected a number or expression, got {text!r} (bad syntax{col})")
        except (ValueError, RecursionError, MemoryError):
            raise ExprError(f"expected a number or expression, got {text!r}") from None
        try:
            value = _walk(tree.body, names, src)
        except RecursionError:
            raise ExprError(f"expression {text!r} is nested too deeply") from None
    if not math.isfinite(value):
        raise ExprError(f"expression {text!r} is not finite")
    return value


def _walk(node: ast.AST, names: Mapping[str, float], src: str) -> float:
    if isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ExprError(f"unsupported literal {v!r} in {src!r}: only numbers")
        try:
            return float(v)
        except OverflowError:  # a 400-digit integer literal
            raise ExprError(f"number too large in {src!r}") from None
    if isinstance(node, ast.Name):
        if node.id not in names:
            known = ", ".join(sorted(names)) or "none"
            raise ExprError(f"undefined name {node.id!r} in {src!r} (defined: {known})")
        return float(names[node.id])
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _walk(node.operand, names, src)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        a = _walk(node.left, names, src)
        b = _walk(node.right, names, src)
        if isinstance(node.op, ast.Div):
            if b == 0.0:
                raise ExprError(f"division by zero in {src!r}")
            return a / b
        return _BINOPS[type(node.op)](a, b)
    if isinstance(node, ast.BinOp):
        op = _SYMBOL.get(type(node.op), type(node.op).__name__)
        raise ExprError(f"unsupported operator {op!r} in {src!r}: only + - * / and parentheses")
    if isinstance(node, ast.Call):
        raise ExprError(f"unsupported function call in {src!r}: only + - * / and parentheses")
    raise ExprError(
        f"unsupported {type(node).__name__} in {src!r}: only numbers, names, + - * / and ()"
    )
