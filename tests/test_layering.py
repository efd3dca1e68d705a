"""No import cycles in the package, function-local imports counted.

Every ``import`` and ``from ... import`` of every module under ``qnav/`` is read with :mod:`ast`, at any
depth of the file (a lazy import inside a function is a dependency all the same: it only runs later).
An import names a module (``from .backends import registry``: ``qnav.backends.registry``) or a package,
whose ``__init__`` it runs (``from .backends import make_backend``: ``qnav.backends``). A cycle is a
strongly connected group of two or more modules (Tarjan's algorithm).
"""

from __future__ import annotations

import ast
from pathlib import Path

import qnav


def module_names(root: Path) -> dict[str, tuple[Path, bool]]:
    """``{dotted name: (file, is_package)}`` for every module of the package at ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        package = parts[-1] == "__init__"
        out[".".join(parts[:-1] if package else parts)] = (path, package)
    return out


def import_graph(root: Path) -> dict[str, set[str]]:
    """``{module: the package's modules it imports}``, function-local imports included."""
    modules = module_names(root)
    top = root.name
    graph = {}
    for name, (path, is_package) in modules.items():
        here = name if is_package else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")[: len(here.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                for alias in node.names:  # a submodule by name, else the module the names come from
                    found.add(f"{module}.{alias.name}" if f"{module}.{alias.name}" in modules else module)
        graph[name] = {m for m in found if m in modules and m != name and m.split(".")[0] == top}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of two or more modules, each sorted (Tarjan)."""
    index, low, stack, on_stack, groups = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return groups


def test_the_package_has_no_import_cycle():
    graph = import_graph(Path(qnav.__file__).parent)
    found = cycles(graph)
    detail = "; ".join(" <-> ".join(f"{m} (imports {sorted(graph[m] & set(g))})" for m in g) for g in found)
    assert not found, f"import cycles: {detail}"


def test_the_checker_finds_a_cycle_hidden_in_a_function(tmp_path):
    """The checker itself: a cycle closed by a function-local relative import, and one through a
    package's ``__init__``, are found; the same package without them has none."""
    pkg = tmp_path / "qnav"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("def f():\n    from .high import g\n    return g\n")
    (pkg / "high.py").write_text("from .low import f\nimport os\n")
    (pkg / "sub" / "__init__.py").write_text("from .inner import h\n")
    (pkg / "sub" / "inner.py").write_text("def h():\n    from qnav.sub import h as again\n")
    (pkg / "alone.py").write_text("from . import low\nfrom qnav.sub import inner\n")
    graph = import_graph(pkg)
    assert graph["qnav.alone"] == {"qnav.low", "qnav.sub.inner"}
    assert cycles(graph) == [["qnav.high", "qnav.low"], ["qnav.sub", "qnav.sub.inner"]]
    (pkg / "low.py").write_text("def f():\n    return 1\n")
    (pkg / "sub" / "inner.py").write_text("def h():\n    return 2\n")
    assert cycles(import_graph(pkg)) == []
