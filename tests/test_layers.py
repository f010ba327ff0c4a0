"""The package's layering, read from the source: two tiers, numba only in the engine, no import
cycles (function-level imports included), the core apart from the env."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "omni_env"


def _modules() -> dict[str, Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = f
    return out


def _imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Every module ``name`` imports, at the top or inside functions."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                parts = parts[: len(parts) - (node.level - 1)]
                mod = ".".join(parts + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                deps.add(sub if sub in known else mod)
        elif isinstance(node, ast.Import):
            deps.update(alias.name for alias in node.names)
    return deps


MODULES = _modules()
GRAPH = {m: _imports(m, p, MODULES) for m, p in MODULES.items()}


def test_numba_is_imported_only_in_the_engine():
    users = {m for m, deps in GRAPH.items() if any(d.split(".")[0] == "numba" for d in deps)}
    assert users and all(m.startswith("omni_env.engine") for m in users), sorted(users)
    for folder in ("scripts", "baselines"):
        for f in (ROOT / folder).rglob("*.py"):
            deps = _imports(f.stem, f, {})
            assert not any(d.split(".")[0] == "numba" for d in deps), f


def test_the_model_tier_does_not_import_the_engine():
    for m, deps in GRAPH.items():
        if m.startswith("omni_env.model"):
            assert not any(d.startswith("omni_env.engine") for d in deps), (m, deps)


def test_core_does_not_import_the_env():
    deps = GRAPH["omni_env.engine.core"] | GRAPH["omni_env.plant_core"]
    assert not deps & {"omni_env.env", "omni_env.vector_env"}


def test_the_xml_reader_is_a_leaf():
    local = {d for d in GRAPH["omni_env.xmlio"] if d in MODULES}
    assert local <= {"omni_env.errors", "omni_env.expr", "omni_env.safe_paths"}, local
    for leaf in ("omni_env.errors", "omni_env.safe_paths"):
        assert not {d for d in GRAPH[leaf] if d in MODULES}, leaf


def test_no_import_cycles():
    edges = {m: {d for d in deps if d in MODULES and d != m} for m, deps in GRAPH.items()}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(u: str) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(edges[u]):
            if state.get(v) == 1:
                cycles.append(" -> ".join(stack[stack.index(v):] + [v]))
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, cycles
