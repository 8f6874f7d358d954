"""The package is a one-way stack of layers (docs/architecture.md): each package may import only the packages
that ``ALLOWED`` declares for it, and the declared graph has no cycle. Every import counts: module-level, inside
functions (lazy imports), under TYPE_CHECKING, and imports written as strings (``importlib.import_module(
"navsim_drivedpo.x")``, ``__import__``, the ``_target_`` and allow-list strings that name a module).

The check reads the source with ``ast`` (nothing is imported), so it also catches imports on paths the other
tests never run.
"""

from __future__ import annotations

import ast
import pathlib
import re
from typing import Dict, FrozenSet, List, Set, Tuple

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "navsim_drivedpo"

_ = frozenset
#: package -> the packages it may import (the source of truth; docs/architecture.md mirrors it). Bottom to top.
ALLOWED: Dict[str, FrozenSet[str]] = {
    "common": _(),
    "scenes": _({"common"}),
    "anchors": _({"common", "scenes"}),
    "simulation": _({"common", "scenes"}),
    "scoring": _({"common", "scenes", "simulation"}),
    "planning": _({"common", "scenes", "simulation", "scoring"}),
    "synthetic": _({"common", "scenes", "scoring", "planning"}),
    "integrations": _({"common", "scenes", "synthetic"}),
    "caches": _({"common", "scenes", "anchors", "simulation", "scoring", "synthetic", "integrations"}),
    "model": _({"common"}),
    "losses": _({"common", "scoring"}),
    "agent": _({"common", "scenes", "anchors", "scoring", "planning", "caches", "losses", "model"}),
    "evaluation": _({"common", "scenes", "simulation", "scoring", "agent"}),
    "training": _({"common", "scenes", "caches", "losses", "model", "agent"}),
    "viz": _({"common", "scenes", "scoring", "agent", "evaluation"}),
    "experiments": _(
        {"common", "scenes", "anchors", "scoring", "synthetic", "caches", "agent", "training", "evaluation", "viz"}
    ),
    "bench": _({"common", "scenes", "anchors", "simulation", "scoring", "synthetic", "caches", "model", "agent"}),
    "cli": _(
        {
            "common",
            "scenes",
            "anchors",
            "simulation",
            "scoring",
            "synthetic",
            "integrations",
            "caches",
            "agent",
            "training",
            "evaluation",
            "viz",
            "experiments",
            "bench",
        }
    ),
}

#: top-level modules (navsim_drivedpo/<name>.py) and the package they belong to
TOP_LEVEL_MODULES: Dict[str, str] = {"__init__": "common", "cli": "cli", "cli_commands": "cli"}

#: a string that names a module of the package: "navsim_drivedpo.<package>[.rest]"
_MODULE_STRING = re.compile(r"^navsim_drivedpo\.([A-Za-z_][A-Za-z0-9_]*)(\.[A-Za-z0-9_.]*)?$")


def _owner(rel: pathlib.Path) -> str:
    """The package name of a file below the package root: its first folder, or its top-level module."""
    if len(rel.parts) > 1:
        return rel.parts[0]
    return TOP_LEVEL_MODULES.get(rel.stem, rel.stem)


def _imported_packages(path: pathlib.Path) -> List[Tuple[str, int]]:
    """(first package component below navsim_drivedpo, line) of every import of this package in ``path``,
    including string constants that name one of its modules."""
    rel = path.relative_to(PACKAGE)
    here = list(rel.parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: List[str] = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)] if node.level > 1 else here
                if node.level - 1 > len(here):
                    raise AssertionError(f"{path}:{node.lineno}: relative import above the package root")
                mod = base + (node.module.split(".") if node.module else [])
                if mod:
                    targets.append(mod[0])
                else:  # "from . import x" at the package root
                    targets.extend(a.name for a in node.names)
            elif node.module and (node.module == "navsim_drivedpo" or node.module.startswith("navsim_drivedpo.")):
                parts = node.module.split(".")[1:]
                targets.extend(parts[:1] if parts else [a.name for a in node.names])
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("navsim_drivedpo."):
                    targets.append(a.name.split(".")[1])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _MODULE_STRING.match(node.value)
            if m:
                targets.append(m.group(1))
        out.extend((t, node.lineno) for t in targets)
    return out


def _edges() -> Dict[str, Set[Tuple[str, str]]]:
    edges: Dict[str, Set[Tuple[str, str]]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        src = _owner(rel)
        for target, line in _imported_packages(path):
            dst = TOP_LEVEL_MODULES.get(target, target)
            if dst != src:
                edges.setdefault(src, set()).add((dst, f"{rel}:{line}"))
    return edges


def _cycle(graph: Dict[str, Set[str]]) -> List[str]:
    """One cycle of ``graph`` as a list of nodes (first == last), or [] when it has none."""
    state: Dict[str, int] = {}
    stack: List[str] = []

    def visit(n: str) -> List[str]:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return []

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return []


def test_every_package_is_declared():
    names = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    names |= {_owner(p.relative_to(PACKAGE)) for p in PACKAGE.glob("*.py")}
    missing = sorted(names - set(ALLOWED))
    assert not missing, f"packages without an entry in tests/test_architecture.py ALLOWED: {missing}"
    unknown = sorted({d for deps in ALLOWED.values() for d in deps} - set(ALLOWED))
    assert not unknown, f"ALLOWED names packages that do not exist: {unknown}"


def test_declared_graph_is_one_way():
    """The declaration itself is a stack: no package may (transitively) be allowed to import itself."""
    cycle = _cycle({k: set(v) for k, v in ALLOWED.items()})
    assert not cycle, "ALLOWED has a cycle: " + " -> ".join(cycle)


def test_imports_are_declared():
    bad = []
    for src, targets in sorted(_edges().items()):
        for dst, where in sorted(targets):
            if dst not in ALLOWED:
                continue  # a module that does not exist is caught by the other tests
            if dst not in ALLOWED.get(src, frozenset()):
                bad.append(f"{where}: {src} imports {dst} (not in ALLOWED[{src!r}])")
    assert not bad, "imports that ALLOWED does not declare:\n" + "\n".join(bad)


def test_no_import_cycle_between_packages():
    cycle = _cycle({src: {d for d, _ in t} for src, t in _edges().items()})
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def _run_on(tmp_path, files: Dict[str, str]):
    """Run test_imports_are_declared on a throw-away package tree made of ``files``."""
    pkg = tmp_path / "navsim_drivedpo"
    for rel, text in {"__init__.py": "", "common/__init__.py": "", "cli/__init__.py": "", **files}.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    globals()["PACKAGE"], old = pkg, PACKAGE
    try:
        test_imports_are_declared()
    finally:
        globals()["PACKAGE"] = old


def test_checker_sees_lazy_imports(tmp_path):
    """The checker is not blind to an import inside a function (the case a plain import-time check misses)."""
    with pytest.raises(AssertionError, match="common imports cli"):
        _run_on(tmp_path, {"common/x.py": "def f():\n    from ..cli import main\n    return main\n"})


@pytest.mark.parametrize(
    "code",
    [
        'import importlib\n\ndef f():\n    return importlib.import_module("navsim_drivedpo.cli.main")\n',
        'def f():\n    return __import__("navsim_drivedpo.cli", fromlist=["main"])\n',
        'TARGETS = ("navsim_drivedpo.cli.main.Thing",)\n',
    ],
    ids=["import_module", "__import__", "target_string"],
)
def test_checker_sees_string_imports(tmp_path, code):
    with pytest.raises(AssertionError, match="common imports cli"):
        _run_on(tmp_path, {"common/x.py": code})


def test_checker_accepts_a_declared_import(tmp_path):
    _run_on(tmp_path, {"cli/x.py": "from ..common import y\n", "common/y.py": ""})
