"""The metric sets have one home (``scoring/metric_sets.py``): no other module restates a metric's NAVSIM name, the
safety threshold tau, a weight table, a weighted term of the score formula or a list of metric names.

The package source is read with ``ast`` (nothing is imported); docstrings are prose and not checked. Each check is
also run on a planted restatement, so that it is known to fail when the rule is broken.
"""

from __future__ import annotations

import ast
import pathlib
import re
from typing import Iterator, List, Set, Tuple

import pytest

from navsim_drivedpo.scoring.metric_sets import METRIC_SETS, TAU

PACKAGE = pathlib.Path(__file__).resolve().parents[2] / "navsim_drivedpo"
HOME = PACKAGE / "scoring" / "metric_sets.py"

#: every NAVSIM metric name of every set (PDMResults fields and the optional EC)
NAVSIM_NAMES: Set[str] = {n for ms in METRIC_SETS.values() for n in (*ms.navsim_names.values(), *ms.optional.values())}
#: our metric names of every set
OUR_NAMES: Set[str] = {m for ms in METRIC_SETS.values() for m in (*ms.names, *ms.optional)}
#: the metrics with a non-zero weight (a ``weight * metric`` term of the formula)
WEIGHTED: Set[str] = {m for ms in METRIC_SETS.values() for m in (*ms.weighted, *ms.optional_weights)}
WEIGHT_VALUES: Set[float] = {
    w for ms in METRIC_SETS.values() for w in (*ms.weights.values(), *ms.optional_weights.values())
}
WEIGHT_VALUES.discard(0.0)
#: (file relative to the package, NAVSIM name) pairs that are not the metric: pdm_scorer's stage timer "comfort"
ALLOWED_NAMES = {("scoring/pdm_scorer.py", "comfort")}
#: packages whose own result fields and per-proposal arrays are named lists of metrics: the scorers
SCORER_PACKAGES = ("scoring/", "planning/")


def _docstrings(tree: ast.AST) -> Set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


def _is_number(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool)


def _metric_ref(node: ast.AST) -> str:
    """The metric a name / attribute / string subscript refers to (``ep``, ``s.ep``, ``s["ep"]``), else ''."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    if isinstance(node, ast.Subscript):
        if isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
            return node.slice.value
    return ""


def _named_tau(name: str) -> bool:
    return "tau" in name.lower()


def violations(source: str, rel: str) -> List[Tuple[int, str]]:
    """(line, what) of every restatement in one module's source; ``rel``: its path below the package."""
    tree = ast.parse(source)
    docs = _docstrings(tree)
    out: List[Tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            if node.value in NAVSIM_NAMES and (rel, node.value) not in ALLOWED_NAMES:
                out.append((node.lineno, f"NAVSIM metric name {node.value!r}"))
        # tau: a number bound to a name, argument, keyword or field called *tau*
        pairs: List[Tuple[str, ast.AST]] = []
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            pairs += [(t.id if isinstance(t, ast.Name) else _metric_ref(t), node.value) for t in targets]
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            a = node.args
            pos = a.posonlyargs + a.args
            pairs += list(zip([x.arg for x in pos[len(pos) - len(a.defaults) :]], a.defaults))
            pairs += [(x.arg, d) for x, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
        if isinstance(node, ast.Call):
            pairs += [(k.arg, k.value) for k in node.keywords if k.arg]
        for name, value in pairs:
            if _named_tau(name) and _is_number(value) and float(value.value) == TAU:
                out.append((value.lineno, f"tau {value.value!r} bound to {name!r}"))
        # a weight table: {metric: number, ...}
        if isinstance(node, ast.Dict):
            keys = [k.value for k in node.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)]
            if len([k for k in keys if k in OUR_NAMES]) >= 2 and node.values and all(map(_is_number, node.values)):
                out.append((node.lineno, f"weight table {keys}"))
        # a weighted term of the score formula: 5 * ep, ep * 5, s["ttc"] * 5, res.hc * 2
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            for num, ref in ((node.left, node.right), (node.right, node.left)):
                if _is_number(num) and float(num.value) in WEIGHT_VALUES and _metric_ref(ref) in WEIGHTED:
                    out.append((node.lineno, f"weighted term {ast.unparse(node)}"))
        # a list of metric names (outside the scorers' own result fields)
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and not rel.startswith(SCORER_PACKAGES):
            names = [e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
            if len([n for n in names if n in OUR_NAMES]) >= 3:
                out.append((node.lineno, f"metric list {names}"))
    return out


def _modules() -> Iterator[Tuple[pathlib.Path, str]]:
    for path in sorted(PACKAGE.rglob("*.py")):
        if path != HOME:
            yield path, path.relative_to(PACKAGE).as_posix()


def test_no_module_restates_a_metric_set():
    found = [f"{rel}:{line}: {what}" for path, rel in _modules() for line, what in violations(path.read_text(), rel)]
    assert not found, "restated outside scoring/metric_sets.py:\n" + "\n".join(found)


def test_shipped_configs_take_tau_from_the_metric_sets():
    """The shipped YAMLs leave tau to its default (``metric_sets.TAU``) instead of restating it."""
    pat = re.compile(r"^\s*tau\s*:\s*[-+0-9.eE]+\s*(#.*)?$")
    found = [
        f"{p.relative_to(PACKAGE)}:{i}: {line.strip()}"
        for p in sorted(PACKAGE.rglob("*.yaml"))
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pat.match(line)
    ]
    assert not found, "\n".join(found)


def test_the_quoted_names_of_the_closing_grep_are_in_the_home_only():
    """``grep -rn '"no_at_fault_collisions"\\|"ego_progress"' navsim_drivedpo``: the metric-set module only."""
    hits = sorted(
        p.relative_to(PACKAGE).as_posix()
        for p in PACKAGE.rglob("*")
        if p.is_file()
        and p.suffix in (".py", ".yaml", ".md", ".txt", ".json")
        and ('"no_at_fault_collisions"' in p.read_text() or '"ego_progress"' in p.read_text())
    )
    assert hits == ["scoring/metric_sets.py"]


@pytest.mark.parametrize(
    "source, what",
    [
        ('COLS = ["token", "ego_progress"]\n', "NAVSIM metric name"),
        ('x = {"lane_keeping": 1}\n', "NAVSIM metric name"),
        ("UNSAFE_TAU = 0.3\n", "tau"),
        ("class C:\n    tau: float = 0.3\n", "tau"),
        ("def f(pdms, tau=0.3):\n    return pdms < tau\n", "tau"),
        ("def f(*, tau=0.3):\n    return tau\n", "tau"),
        ("loss(x, tau=0.3)\n", "tau"),
        ('W = {"ep": 5.0, "ttc": 5.0, "c": 2.0}\n', "weight table"),
        ("s = nc * dac * (5 * ep + 5 * ttc + 2 * c) / 12\n", "weighted term"),
        ('s = r["ep"] * 5 + r["ttc"] * 5\n', "weighted term"),
        ("s = res.lk * 2\n", "weighted term"),
        ('KEYS = ("nc", "dac", "ep", "ttc", "c")\n', "metric list"),
    ],
)
def test_each_rule_catches_a_planted_restatement(source, what):
    found = violations(source, "evaluation/planted.py")
    assert any(w.startswith(what) for _, w in found), found


@pytest.mark.parametrize(
    "source",
    [
        '"""Docstring naming ego_progress and tau = 0.3 in prose."""\n',
        "ms = get_metric_set('v2')\nx = ms.navsim_names['ep']\n",
        "def f(tau=TAU):\n    return tau\n",
        "alpha = 0.3\n",
        "y = 5 * speed\n",
        'KEYS = ("token", "valid")\n',
    ],
)
def test_reading_the_metric_sets_is_not_a_restatement(source):
    assert violations(source, "evaluation/planted.py") == []
