"""The package's layers (docs/architecture.md): each subpackage imports only its own layer, the
base modules and the layers below it; no import cycles; no module-level __getattr__. Read from
the source with ast, imports inside functions counted (a late import hides an edge, it does not
remove it)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "finger_rl"
# lowest first; a module may import its own layer, the base and any layer before its own
LAYERS = ("model", "sim", "tasks", "control", "agents", "eval", "learn", "deploy", "cli")
# the base, lowest first: any layer may import these, and each only the ones before it
BASE = ("errors", "toolchain", "io")
TOP = ("__init__", "__main__")  # the package's face: load_policy, the env ids, `python -m finger_rl`


def modules(root: Path = PACKAGE) -> dict[str, Path]:
    out = {}
    for f in sorted(root.rglob("*.py")):
        parts = list(f.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def imports(name: str, path: Path, known) -> set[str]:
    """The package's modules that module `name` imports, anywhere in its body."""
    is_pkg = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_pkg else name.split(".")[:-1]
                base = ".".join(here[: len(here) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name and t.split(".")[0] == "finger_rl" and not name.startswith(t + "."):
                found.add(t)
    return found


def graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    mods = modules(root)
    return {m: imports(m, f, mods) for m, f in mods.items()}


def layer(module: str) -> str:
    parts = module.split(".")[1:]
    if not parts:
        return "__init__"
    return parts[0]


def rank(module: str) -> int:
    """Negative for the base, the layer's place in LAYERS, len(LAYERS) for the package's face."""
    name = layer(module)
    if name in BASE:
        return BASE.index(name) - len(BASE)
    if name in TOP:
        return len(LAYERS)
    return LAYERS.index(name)


def upward(edges: dict[str, set[str]]) -> list[str]:
    bad = []
    for m, targets in sorted(edges.items()):
        for t in sorted(targets):
            if rank(t) > rank(m):
                bad.append(f"{m} -> {t}")
    return bad


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_every_module_is_in_a_layer():
    for m in modules():
        name = layer(m)
        assert name in LAYERS or name in BASE or name in TOP or name == "pretrained", m


def test_each_layer_imports_only_the_ones_below_it():
    assert upward(graph()) == []


def test_no_import_cycles():
    assert cycles(graph()) == []


def test_no_module_level_getattr():
    shims = [
        m
        for m, f in modules().items()
        for node in ast.parse(f.read_text()).body
        if isinstance(node, ast.FunctionDef) and node.name == "__getattr__"
    ]
    assert shims == []


def test_no_private_names_imported_from_another_module():
    found = []
    for m, f in modules().items():
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("finger_rl"):
                found += [
                    f"{m}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert found == []


@pytest.mark.parametrize(
    "low, high",
    [("model/finger.py", "finger_rl.tasks.env"), ("sim/dynamics.py", "finger_rl.cli.app")],
)
def test_an_upward_import_fails(tmp_path, low, high):
    """The checks see an upward import, also one inside a function, and the cycle it makes."""
    import shutil

    copy = tmp_path / "finger_rl"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__", "pretrained"))
    target = copy / low
    module, _, name = high.rpartition(".")
    target.write_text(target.read_text() + f"\n\ndef _late():\n    from {module} import {name}\n")
    edges = graph(copy)
    low_module = "finger_rl." + low.removesuffix(".py").replace("/", ".")
    assert f"{low_module} -> {high}" in upward(edges)
    assert any(low_module in c for c in cycles(edges))


def test_no_test_module_imports_another():
    """Shared helpers live in conftest.py and helpers.py; test modules import neither each other
    nor the tests folder as a package."""
    found = []
    for f in sorted(PACKAGE.parent.joinpath("tests").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            found += [f"{f.name}: {n}" for n in names if n.split(".")[0].startswith("test") or n == "tests"]
    assert found == []
