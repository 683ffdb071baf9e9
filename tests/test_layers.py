"""The package's modules import one way, layer by layer, and no two modules import each other in a circle.

Every ``import`` and ``from ... import`` of every module of ``deftrack_cli`` counts, wherever it is
written: at the top, inside a function (the lazy imports that keep start-up light) or under
``TYPE_CHECKING``.  A layer may import the layers below it, and its own modules; never a layer above
it, nor a sibling on its own row (``viz`` does not compute, ``sim`` does not draw, ``analysis`` does
neither).  docs/architecture.md states the same rule.  A new module must be placed in a layer here.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "deftrack_cli"

# Rows from the top down; the groups of one row are siblings.  A module belongs to the group of the
# longest prefix naming it (``deftrack_cli.io.fast.codec`` -> io.fast, ``deftrack_cli.io.parts`` -> io).
LAYERS: tuple[dict[str, tuple[str, ...]], ...] = (
    {"cli": ("deftrack_cli.cli", "deftrack_cli.__main__")},
    {"commands": ("deftrack_cli.commands",)},
    {"analysis": ("deftrack_cli.analysis", "deftrack_cli.segment"),
     "viz": ("deftrack_cli.viz",),
     "sim": ("deftrack_cli.sim",)},
    {"core": ("deftrack_cli.contact", "deftrack_cli.rest_position", "deftrack_cli.observer", "deftrack_cli.control",
              "deftrack_cli.phases", "deftrack_cli.metrics", "deftrack_cli.timeline", "deftrack_cli.checks",
              "deftrack_cli.headline", "deftrack_cli.methods", "deftrack_cli.synthetic")},
    {"io": ("deftrack_cli.io",)},
    {"io.fast": ("deftrack_cli.io.fast",)},
    {"base": ("deftrack_cli", "deftrack_cli.errors", "deftrack_cli.model", "deftrack_cli.config",
              "deftrack_cli.progress", "deftrack_cli.forked")},
)

def module_names() -> dict[str, Path]:
    """Dotted name -> file of every module of the package (a package is its ``__init__.py``)."""
    names = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        names[".".join(parts)] = path
    return names


def imported(name: str, path: Path, modules: dict[str, Path]) -> Iterator[tuple[str, int]]:
    """The package's modules that ``name`` imports anywhere in its file, with the line of each import."""
    here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here[:len(here) - node.level + 1]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            # ``from deftrack_cli.io import kernels`` imports a module, ``from deftrack_cli.io import read_run`` a name
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # ``import deftrack_cli.io.parts as p``: the module itself
                target = target.rpartition(".")[0]
            if target.startswith("deftrack_cli") and target != name:
                yield target, node.lineno


def import_graph() -> dict[str, dict[str, int]]:
    modules = module_names()
    graph: dict[str, dict[str, int]] = {}
    for name, path in modules.items():
        edges = graph.setdefault(name, {})
        for target, line in imported(name, path, modules):
            edges.setdefault(target, line)
    return graph


def layer_of(module: str) -> tuple[int, str] | None:
    """(row, group) of the longest prefix that names ``module``; None when no layer does."""
    best: tuple[int, int, str] | None = None
    for row, groups in enumerate(LAYERS):
        for group, prefixes in groups.items():
            for prefix in prefixes:
                if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[0]):
                    best = (len(prefix), row, group)
    return None if best is None else (best[1], best[2])


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_module_has_a_layer() -> None:
    unplaced = [name for name in module_names() if layer_of(name) is None]
    assert not unplaced, f"place these modules in a layer of tests/test_layers.py: {unplaced}"


def test_no_module_imports_a_layer_above_it_or_a_sibling() -> None:
    graph = import_graph()
    wrong = []
    for name, edges in sorted(graph.items()):
        source = layer_of(name)
        for target, line in sorted(edges.items()):
            to = layer_of(target)
            if source is None or to is None:
                continue
            if to[1] != source[1] and to[0] <= source[0]:
                where = "above" if to[0] < source[0] else "beside"
                wrong.append(f"{name} ({source[1]}) imports {target} ({to[1]}, {where} it) at line {line}")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle() -> None:
    graph = import_graph()
    found = cycles(graph)
    described = ["; ".join(f"{a} -> {b} (line {graph[a][b]})" for a in cycle for b in cycle if b in graph[a])
                 for cycle in found]
    assert not found, "\n".join(described)


# The walk itself, on made-up modules: what it must find, so that the checks above can fail.
@pytest.mark.parametrize(("source", "expected"), [
    ("import deftrack_cli.io.parts as parts\n", {"deftrack_cli.io.parts"}),
    ("def f():\n    from deftrack_cli.analysis import estimate_run\n", {"deftrack_cli.analysis"}),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from deftrack_cli.sim.loop import Tracker\n",
     {"deftrack_cli.sim.loop"}),
    ("from deftrack_cli.io import kernels_gone, parts\n", {"deftrack_cli.io", "deftrack_cli.io.parts"}),
    ("from . import cleanup\nfrom .base import ReadOptions\n", {"deftrack_cli.io.cleanup", "deftrack_cli.io.base"}),
    ("import numpy as np\nfrom collections import abc\n", set()),
])
def test_the_walk_finds_imports_anywhere(tmp_path: Path, source: str, expected: set[str]) -> None:
    path = tmp_path / "mcap_reader.py"
    path.write_text(source, encoding="utf-8")
    modules = {name: Path() for name in ("deftrack_cli.io", "deftrack_cli.io.parts", "deftrack_cli.io.cleanup",
                                         "deftrack_cli.io.base", "deftrack_cli.analysis", "deftrack_cli.sim.loop")}
    assert {target for target, _line in imported("deftrack_cli.io.mcap_reader", path, modules)} == expected


def test_cycles_and_layers_are_told_apart() -> None:
    assert cycles({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b": 1}, "b": {}}) == []
    assert layer_of("deftrack_cli.io.fast.codec") == (5, "io.fast")
    assert layer_of("deftrack_cli.io.parts") == (4, "io")
    assert layer_of("deftrack_cli.viz.plot") == (2, "viz")
    assert layer_of("deftrack_cli.errors") == (6, "base")
    assert layer_of("numpy") is None
