"""The package layers read off the tree, and imports only point down them.

Every import statement of every module is read with `ast`, function-local ones included (a
local import that would close a cycle is a cycle all the same). The test fails on an import
cycle between modules, on an import that points up the layers below, and on fusionloc code
outside `fusionloc.experiments` and `fusionloc.commands` that imports simloc beyond its shared
format, geometry and errors.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

from tests.conftest import ROOT

# Lower rank = lower layer; a module may import modules of its own or a lower rank only.
LAYERS = {
    "simloc": [
        ["simloc.errors"],
        ["simloc.geometry"],
        ["simloc.format"],
        ["simloc.sensors", "simloc.scene"],
        ["simloc.dataset"],
        ["simloc.render"],
        ["simloc.commands"],
        ["simloc.__main__"],
    ],
    "fusionloc": [
        ["fusionloc.errors"],
        ["fusionloc.data"],
        ["fusionloc.models"],
        ["fusionloc.evaluation"],
        ["fusionloc.training"],
        ["fusionloc.experiments"],
        ["fusionloc.commands"],
        ["fusionloc.__main__"],
    ],
}
# The simloc that fusionloc's library may use: the dataset format and what it stands on.
SHARED = ("simloc.errors", "simloc.geometry", "simloc.format")
# Within a package the sensors and the scene builder share a layer; these are the only
# sanctioned imports between them (material flags live with the sensors that read them).
SAME_LAYER_OK = {("simloc.scene", "simloc.sensors")}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in ("simloc", "fusionloc") for p in (ROOT / pkg).rglob("*.py")}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules that `name` imports, anywhere in its file."""
    out = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for t in targets:
            while t and t not in known:  # `from pkg import name` names an attribute, not a module
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {n: _imports(n, p, known) for n, p in mods.items()}


def _layer(mod: str) -> tuple[str, int, str] | None:
    top = mod.split(".")[0]
    for rank, group in enumerate(LAYERS.get(top, [])):
        for prefix in group:
            if mod == prefix or mod.startswith(prefix + "."):
                return top, rank, prefix
    return None


def test_every_module_has_a_layer():
    missing = [m for m in _graph() if _layer(m) is None and m not in ("simloc", "fusionloc")]
    assert not missing, f"modules outside every layer of tests/test_layers.py: {missing}"


def test_one_name_for_each_module():
    """No module stands in for another (the 0.1 names were such aliases: a module that replaced
    itself in sys.modules by the real one), so each thing is imported by one name only."""
    aliases = [n for n, p in _modules().items() if "sys.modules[__name__]" in p.read_text()]
    assert not aliases, f"modules that alias another module: {aliases}"


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if m not in graph:
                continue
            # a package __init__ re-exporting its own modules is not a cycle with them
            if m.startswith(n + ".") and (ROOT / n.replace(".", "/") / "__init__.py").is_file():
                continue
            if state.get(m) == 1:
                cycle = stack[stack.index(m):] + [m]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_imports_point_down_the_layers():
    bad = []
    for mod, deps in _graph().items():
        here = _layer(mod)
        if here is None:
            continue
        for dep in deps:
            there = _layer(dep)
            if there is None or there[0] != here[0]:
                continue
            if there[1] > here[1]:
                bad.append(f"{mod} -> {dep} (layer {here[2]} imports the higher layer {there[2]})")
            elif there[1] == here[1] and there[2] != here[2] and (here[2], there[2]) not in SAME_LAYER_OK:
                bad.append(f"{mod} -> {dep} ({here[2]} and {there[2]} share a layer and must not import each other)")
    assert not bad, "\n".join(sorted(bad))


def test_fusionloc_library_uses_only_the_shared_format_of_simloc():
    """fusionloc reads datasets from disk: below its experiments and commands it never imports the
    renderer, the scene builder or the sensor models, only simloc's format, geometry and errors."""
    bad = []
    for mod, deps in _graph().items():
        if not mod.startswith("fusionloc") or mod.startswith(("fusionloc.experiments", "fusionloc.commands")):
            continue
        for dep in deps:
            if dep.startswith("simloc") and not dep.startswith(SHARED):
                bad.append(f"{mod} -> {dep}")
    assert not bad, "fusionloc's library imports simloc beyond its shared format:\n" + "\n".join(sorted(bad))


def test_simloc_never_imports_fusionloc_or_torch():
    bad = [f"{m} -> {d}" for m, deps in _graph().items() if m.startswith("simloc")
           for d in deps if d.startswith("fusionloc")]
    assert not bad, bad
    for name, path in _modules().items():
        if name.startswith("simloc"):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                    assert not any(n.split(".")[0] == "torch" for n in names), f"{name} imports torch"


def test_pyproject_lists_every_package():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    tree = {_module_name(p.parent / "__init__.py") for pkg in ("simloc", "fusionloc")
            for p in (ROOT / pkg).rglob("__init__.py")}
    assert tree | {"simloc.scenes"} == listed
