"""Safe arithmetic for attribute values (omni_env.expr)."""

import pytest

from omni_env.expr import ExprError, evaluate, is_name


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("2", 2.0),
        (" 0.5 ", 0.5),
        (".5", 0.5),
        ("1e-3", 1e-3),
        ("-2.5E+2", -250.0),
        ("08", 8.0),  # a plain number with a leading zero, as hand-written files have
        ("1 + 2 * 3", 7.0),
        ("(1 + 2) * 3", 9.0),
        ("-(1 - 4) / 2", 1.5),
        ("--1", 1.0),
        ("+3", 3.0),
        ("7 / 2", 3.5),
    ],
)
def test_numbers_and_operators(text, value):
    assert evaluate(text) == pytest.approx(value, rel=0, abs=1e-15)


def test_names():
    names = {"borderline_y": 1.6, "w": 0.02}
    assert evaluate("borderline_y/2", names) == pytest.approx(0.8)
    assert evaluate("-w + 0.01", names) == pytest.approx(-0.01)
    assert evaluate("(borderline_y - 2*w) / 4", names) == pytest.approx((1.6 - 0.04) / 4)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("", "empty"),
        ("1 +", "bad syntax"),
        ("2 ** 3", "'**'"),
        ("7 % 2", "'%'"),
        ("__import__('os')", "function call"),
        ("open", "undefined name 'open'"),
        ("x.real", "Attribute"),
        ("a[0]", "Subscript"),
        ("'text'", "literal"),
        ("True", "literal"),
        ("1j", "literal"),
        ("1 / (2 - 2)", "division by zero"),
        ("1e400", "not finite"),
        ("1 if 1 else 2", "IfExp"),
        ("1 < 2", "Compare"),
    ],
)
def test_rejected(text, fragment):
    with pytest.raises(ExprError) as info:
        evaluate(text, {"a": 1.0})
    assert fragment in str(info.value)


def test_undefined_name_lists_defined_ones():
    with pytest.raises(ExprError) as info:
        evaluate("W + t", {"W": 2.0, "h": 0.1})
    msg = str(info.value)
    assert "undefined name 't'" in msg and "W, h" in msg


def test_no_eval_side_effects():
    # a payload that eval would run is refused before anything executes
    with pytest.raises(ExprError):
        evaluate("(lambda: 1)()")
    with pytest.raises(ExprError):
        evaluate("[x for x in ()]")


def test_too_long():
    with pytest.raises(ExprError, match="longer"):
        evaluate("1+" * 600 + "1")


def test_is_name():
    assert is_name("borderline_y") and is_name("_w2")
    assert not is_name("2w") and not is_name("a-b") and not is_name("")
