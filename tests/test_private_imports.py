"""No module of the package uses another package's private names: no ``from <other package>... import _name``,
no import from another package's private module (``from ..viz._mpl import x``), and no ``module._name``
attribute on a module or object imported from another package. A package is a first-level folder of
navsim_drivedpo (as in tests/test_architecture.py); inside one package, private names are shared freely.

The check reads the source with ``ast`` (nothing is imported). It sees imports everywhere in a file (module level,
inside functions) and attribute access on the names those imports bind; it cannot see private attributes of
objects whose type it does not know (``ctx._x`` on a parameter).
"""

from __future__ import annotations

import ast
import pathlib
from typing import Dict, List, Optional, Sequence

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "navsim_drivedpo"


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _owner(parts: Sequence[str]) -> str:
    """The package of a module path below navsim_drivedpo (its first component; top-level modules own themselves)."""
    return parts[0] if parts else ""


def _absolute(node: ast.ImportFrom, here: List[str]) -> Optional[List[str]]:
    """The module path below navsim_drivedpo that ``node`` imports from, or None when it is not this package."""
    if node.level:
        base = here[: len(here) - (node.level - 1)] if node.level > 1 else list(here)
        return base + (node.module.split(".") if node.module else [])
    if node.module and (node.module == "navsim_drivedpo" or node.module.startswith("navsim_drivedpo.")):
        return node.module.split(".")[1:]
    return None


def private_uses(path: pathlib.Path, root: pathlib.Path) -> List[str]:
    """'file:line: what' for every use of another package's private name in ``path`` (a file below ``root``)."""
    rel = path.relative_to(root)
    here = list(rel.parts[:-1])
    mine = _owner(list(rel.parts[:-1]) or [rel.stem])
    tree = ast.parse(path.read_text(), str(path))
    foreign: Dict[str, str] = {}  # local name bound to another package's module or object -> its dotted path
    out: List[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = _absolute(node, here)
            if mod is None:
                continue
            for a in node.names:
                full = mod + ([a.name] if mod or a.name != "*" else [])
                if not full or _owner(full) == mine or a.name == "*":
                    continue
                dotted = ".".join(full)
                if any(_private(p) for p in full[1:]):
                    out.append(f"{rel}:{node.lineno}: imports {dotted}")
                foreign[a.asname or a.name] = dotted
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] != "navsim_drivedpo" or len(parts) < 2 or _owner(parts[1:]) == mine:
                    continue
                if any(_private(p) for p in parts[2:]):
                    out.append(f"{rel}:{node.lineno}: imports {a.name}")
                if a.asname:
                    foreign[a.asname] = ".".join(parts[1:])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and _private(node.attr):
            base = foreign.get(node.value.id)
            if base is not None:
                out.append(f"{rel}:{node.lineno}: uses {base}.{node.attr}")
    return out


def _violations(root: pathlib.Path) -> List[str]:
    return [v for path in sorted(root.rglob("*.py")) for v in private_uses(path, root)]


def test_no_package_uses_another_packages_private_names():
    bad = _violations(PACKAGE)
    assert not bad, "private names used across packages:\n" + "\n".join(bad)


def _tree(tmp_path: pathlib.Path, files: Dict[str, str]) -> pathlib.Path:
    root = tmp_path / "navsim_drivedpo"
    for rel, text in {"__init__.py": "", "a/__init__.py": "", "b/__init__.py": "", **files}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


@pytest.mark.parametrize(
    "code,what",
    [
        ("from ..a.m import _hidden\n", "imports a.m._hidden"),
        ("def f():\n    from navsim_drivedpo.a.m import public, _hidden as h\n    return h\n", "imports a.m._hidden"),
        ("from ..a._private_mod import thing\n", "imports a._private_mod.thing"),
        ("from ..a import m\n\nx = m._hidden\n", "uses a.m._hidden"),
        ("import navsim_drivedpo.a.m as mm\n\nx = mm._hidden()\n", "uses a.m._hidden"),
    ],
)
def test_planted_violation_is_found(tmp_path, code, what):
    """The checker fails on each planted form of a cross-package private use (the test can fail)."""
    root = _tree(tmp_path, {"a/m.py": "_hidden = 1\npublic = 2\n", "b/user.py": code})
    bad = _violations(root)
    assert len(bad) == 1 and bad[0].startswith("b/user.py:") and bad[0].endswith(what), bad
    with pytest.raises(AssertionError, match="private names used across packages"):
        assert not bad, "private names used across packages:\n" + "\n".join(bad)


def test_private_names_inside_one_package_and_dunders_are_allowed(tmp_path):
    root = _tree(
        tmp_path,
        {
            "a/m.py": "_hidden = 1\n",
            "a/sub/__init__.py": "",
            "a/sub/user.py": "from ..m import _hidden\nfrom .. import m\n\nx = m._hidden\n",
            "b/user.py": "from ..a import m\nfrom ..a.m import __doc__ as d\n\nx = m.__name__\n",
        },
    )
    assert _violations(root) == []
