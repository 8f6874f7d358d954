"""NAVSIM parity where NAVSIM's own decision follows the platform's floating-point rounding (docs/pdms.md,
"Metrics that can differ between machines").

nuPlan decides "agent ahead" (TTC) and "agent behind" (NC, TTC) with arccos(e . v / |v|), e = (cos h, sin h) the
ego heading and v the vector from the ego rear axle to the object centroid, both 1-D float64 arrays, the dot
product and the norm taken by numpy's ``np.dot`` / ``np.linalg.norm`` (BLAS ddot). For an object on the ego's
axis the exact dot product is within half an ulp of +-1, and the rounded one is 1 - 1 ulp (angle ~1.5e-8 rad,
ahead), 1 (angle 0, ahead) or 1 + 1 ulp (NaN: neither ahead nor behind) depending on whether the BLAS kernel
fuses its multiply-adds, on numpy's sin / cos / arccos and on the last bits of the simulated pose. The golden
fixtures hold one machine's rounding there, so a fixed expectation cannot hold on every machine.

:func:`check_against_navsim` scores a fixture with the scorer under test and decides the expectation per
candidate:

* every "ambiguous" row (a pose / centroid pair whose dot product, written here from its definition and
  evaluated with the running machine's numpy, lies within :data:`EDGE_ULPS` ulps of +-1, or whose angle lies within
  :data:`ANGLE_EDGE` rad of the 30 / 150 deg thresholds) can round either way on some platform;
* the scorer is run once per assignment of those rows' outcomes (row values forced in
  ``collisions._relative_angle``), which gives the values NAVSIM can give for each candidate on some platform;
* a candidate whose values do not depend on the assignment must equal the stored NAVSIM values exactly (the
  usual parity test, nothing re-derived);
* for a candidate that hinges on the rounding, the stored NAVSIM values must be among the values some
  assignment gives (else the fixture disagrees with the scorer for another reason), and the scorer's values
  must equal those of the assignment that nuPlan's expression gives on the RUNNING machine;
* at every ambiguous row the scorer's own angle must lead to the decision (ahead, behind) that nuPlan's
  expression gives on the running machine.

:class:`Arithmetic` models another platform's ddot (fused or plain multiply-adds) for the tests that simulate
one (tests/scoring/test_navsim_parity_collinear.py).
"""

from __future__ import annotations

import contextlib
import math
import types
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

import navsim_drivedpo.scoring.collisions as col

EPS = float(np.finfo(np.float64).eps)  # the ulp of 1 from above; below 1 the ulp is EPS / 2
#: a dot product this many ulps (EPS) or fewer from +-1 may round past +-1 on some platform: each of cos, sin,
#: the norm's square root, the two divisions and the two-term sum errs by <= 1 ulp, fused or not
EDGE_ULPS = 8
#: rad: an angle this close to the 30 / 150 deg thresholds may fall on either side on some platform
ANGLE_EDGE = 1e-12
#: the prefilter (plain arithmetic): rows farther than this from +-1 or from a threshold are decided alike everywhere
_PREFILTER = 1e-9
MAX_SLOTS = 7  # at most 2**7 scorer runs per fixture


def _fma(a: float, b: float, c: float) -> float:
    """a * b + c with one rounding (exact rational arithmetic, then float(): correctly rounded)."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


@dataclass(frozen=True)
class Arithmetic:
    """How a platform evaluates the 2-vector dot product and norm of nuPlan's expression."""

    name: str
    dot: Callable[[np.ndarray, np.ndarray], float]
    norm: Callable[[np.ndarray], float]


#: the running machine: numpy's own np.dot / np.linalg.norm (the BLAS ddot of the installed numpy on the running CPU)
HERE = Arithmetic("the running machine", lambda a, b: float(np.dot(a, b)), lambda v: float(np.linalg.norm(v)))
#: a ddot whose loop is compiled into fused multiply-adds: fma(a1, b1, a0 * b0)
FUSED = Arithmetic(
    "fused ddot",
    lambda a, b: _fma(float(a[1]), float(b[1]), float(a[0]) * float(b[0])),
    lambda v: math.sqrt(_fma(float(v[1]), float(v[1]), float(v[0]) * float(v[0]))),
)
#: a ddot with separate multiplies and adds: a0 * b0 + a1 * b1
PLAIN = Arithmetic(
    "plain ddot",
    lambda a, b: float(a[0]) * float(b[0]) + float(a[1]) * float(b[1]),
    lambda v: math.sqrt(float(v[0]) * float(v[0]) + float(v[1]) * float(v[1])),
)


def nuplan_dot(x: float, y: float, h: float, cx: float, cy: float, arith: Arithmetic = HERE) -> float:
    """The dot product of nuPlan's relative angle for the ego pose (x [m], y [m], h [rad]) and an object
    centroid (cx, cy) [m]: e . (v / |v|) with e = (cos h, sin h), v = (cx - x, cy - y) as 1-D float64 arrays."""
    v = np.array([cx - x, cy - y], dtype=np.float64)
    e = np.array([np.cos(h), np.sin(h)], dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return arith.dot(e, v / arith.norm(v))


def nuplan_angle(x: float, y: float, h: float, cx: float, cy: float, arith: Arithmetic = HERE) -> float:
    """nuPlan's relative angle [rad] of the centroid seen from the pose: arccos of :func:`nuplan_dot`, NaN where
    the rounded dot product leaves [-1, 1]."""
    with np.errstate(invalid="ignore"):
        return float(np.arccos(nuplan_dot(x, y, h, cx, cy, arith)))


def decision(angle: float) -> Tuple[bool, bool]:
    """(ahead, behind) as nuPlan decides them (NaN: neither)."""
    return bool(angle < col.AHEAD), bool(angle > col.BEHIND)


def outcomes(dot: float, angle: float) -> Tuple[float, ...]:
    """The angles the row can take on some platform, as distinct decisions: one if the row is not ambiguous."""
    if abs(dot - 1.0) <= EDGE_ULPS * EPS:
        return (0.0, math.nan)  # ahead / NaN
    if abs(dot + 1.0) <= EDGE_ULPS * EPS:
        return (math.pi, math.nan)  # behind / NaN
    for thr in (col.AHEAD, col.BEHIND):
        if abs(angle - thr) <= ANGLE_EDGE:
            return (thr - 1e-9, thr + 1e-9)
    return (angle,)


Key = Tuple[float, float, float, float, float]


class _Recorder:
    """Wraps ``collisions._relative_angle``: records the ambiguous rows, checks the scorer's decision there
    against nuPlan's expression on the modelled machine, and (``assign``) forces the rows' outcomes."""

    def __init__(self, arith: Arithmetic):
        self.arith = arith
        self.rows: Dict[Key, Tuple[Tuple[float, ...], float]] = {}  # key -> (outcomes, nuPlan angle)
        self.disagree: List[Tuple[Key, float, float]] = []  # (key, scorer angle, nuPlan angle)
        self.assign: Optional[Callable[[Key], float]] = None
        self._orig = col._relative_angle

    def __call__(self, rear: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        ang = np.array(self._orig(rear, centroid), dtype=np.float64)
        dx, dy = centroid[:, 0] - rear[:, 0], centroid[:, 1] - rear[:, 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            n = np.sqrt(dx * dx + dy * dy)
            plain = np.cos(rear[:, 2]) * (dx / n) + np.sin(rear[:, 2]) * (dy / n)
            near = ~(np.abs(np.abs(plain) - 1.0) > _PREFILTER)
            pa = np.arccos(np.clip(plain, -1.0, 1.0))
            near |= (np.abs(pa - col.AHEAD) < _PREFILTER) | (np.abs(pa - col.BEHIND) < _PREFILTER)
        for i in np.flatnonzero(near):
            key = (
                float(rear[i, 0]),
                float(rear[i, 1]),
                float(rear[i, 2]),
                float(centroid[i, 0]),
                float(centroid[i, 1]),
            )
            d = nuplan_dot(*key, self.arith)
            with np.errstate(invalid="ignore"):
                a = float(np.arccos(d))
            outs = outcomes(d, a)
            if self.assign is None and decision(ang[i]) != decision(a):
                self.disagree.append((key, float(ang[i]), a))
            if len(outs) > 1:
                self.rows[key] = (outs, a)
                if self.assign is not None:
                    ang[i] = self.assign(key)
        return ang


@contextlib.contextmanager
def recording(arith: Arithmetic = HERE) -> Iterator[_Recorder]:
    """``collisions._relative_angle`` wrapped by a :class:`_Recorder` for the duration of the block."""
    rec = _Recorder(arith)
    col._relative_angle = rec
    try:
        yield rec
    finally:
        col._relative_angle = rec._orig


def _same(got: np.ndarray, want: np.ndarray, tol: float) -> np.ndarray:
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    both_nan = np.isnan(got) & np.isnan(want)
    with np.errstate(invalid="ignore"):
        return both_nan | (np.abs(got - want) <= tol)


def _candidates_of(keys: Sequence[Key], states: np.ndarray) -> List[Optional[set]]:
    """For each key the candidates whose simulated rear-axle pose it is (None: not a candidate's pose, e.g. the
    reference's or the human's, which every candidate's values may depend on)."""
    where: Dict[bytes, set] = {}
    for c in range(states.shape[0]):
        for t in range(states.shape[1]):
            where.setdefault(np.ascontiguousarray(states[c, t, :3], dtype=np.float64).tobytes(), set()).add(c)
    return [where.get(np.array(k[:3], dtype=np.float64).tobytes()) for k in keys]


def _slots(keys: Sequence[Key], owners: List[Optional[set]], n: int) -> Dict[Key, int]:
    """A bit per key such that the keys one candidate depends on (its own and the shared ones) have distinct
    bits: then 2**max(bit + 1) runs give every candidate every combination of its keys' outcomes."""
    every = set(range(n))
    order = sorted(range(len(keys)), key=lambda i: -(n + 1 if owners[i] is None else len(owners[i])))
    used: Dict[int, set] = {c: set() for c in range(n)}
    slot: Dict[Key, int] = {}
    for i in order:
        cands = every if owners[i] is None else owners[i]
        taken = set().union(*(used[c] for c in cands)) if cands else set()
        s = next(b for b in range(len(keys) + 1) if b not in taken)
        slot[keys[i]] = s
        for c in cands:
            used[c].add(s)
    return slot


def _spread(sub: Dict[str, np.ndarray], full: Dict[str, np.ndarray], rows: np.ndarray) -> Dict[str, np.ndarray]:
    """The full run's values with those of ``rows`` replaced by a run of those rows only."""
    out = {k: np.array(v, dtype=np.float64, copy=True) for k, v in full.items()}
    for k in out:
        out[k][rows] = sub[k]
    return out


@dataclass
class EdgeReport:
    """What :func:`check_against_navsim` found: ambiguous rows, candidates whose NAVSIM values hinge on them,
    and the candidates (of those) where the running machine's expectation differs from the stored one."""

    ambiguous_rows: int
    hinge: List[int]
    rederived: List[int]
    runs: int
    result: object = None  # the scorer's result (the run without forced rows)


def check_against_navsim(
    run: Callable[[], object],
    stored: Dict[str, np.ndarray],
    tolerances: Dict[str, float],
    values: Callable[[object], Dict[str, np.ndarray]],
    label: str = "",
    arith: Arithmetic = HERE,
    run_rows: Optional[Callable[[np.ndarray], object]] = None,
) -> EdgeReport:
    """Assert that the scorer equals NAVSIM on the machine modelled by ``arith`` (default: this one).

    ``run()`` scores the fixture's candidates and returns a result with ``states`` (P, T, >= 3) (the simulated
    candidate states, global rear axle x, y, heading); ``values(result)`` -> {name: (P,) array} of the compared
    values, ``stored`` the NAVSIM values under the same names, ``tolerances`` {name: absolute tolerance} (0 for
    discrete metrics; NaN equals NaN). ``run_rows(rows)``, when given, scores only the candidates ``rows`` (each
    candidate scored on its own, as the reactive scorer does): the runs that enumerate the roundings then score
    only the candidates with ambiguous rows, provided their simulated states are the full run's bit for bit."""
    with recording(arith) as rec:
        res = run()
        got = values(res)
        assert not rec.disagree, (
            f"{label}: at {len(rec.disagree)} rows the scorer's ahead / behind decision differs from nuPlan's "
            f"expression on {arith.name}, e.g. pose and centroid {rec.disagree[0][0]}: scorer angle "
            f"{rec.disagree[0][1]!r}, nuPlan's {rec.disagree[0][2]!r}"
        )
        keys = sorted(rec.rows)
        n = len(next(iter(got.values())))
        names = list(tolerances)
        if keys:
            owners = _candidates_of(keys, np.asarray(res.states))
            slot = _slots(keys, owners, n)
            m = max(slot.values()) + 1
            assert m <= MAX_SLOTS, f"{label}: {len(keys)} ambiguous rows need 2**{m} runs"
            rerun = lambda: values(run())
            if run_rows is not None and all(o is not None for o in owners):
                rows = np.array(sorted(set().union(*owners)))
                sub = run_rows(rows)
                if np.array_equal(np.asarray(sub.states), np.asarray(res.states)[rows]):
                    rerun = lambda: _spread(values(run_rows(rows)), got, rows)
            combos = []
            for j in range(2**m):
                rec.assign = lambda k, j=j: rec.rows[k][0][(j >> slot[k]) & 1] if k in slot else rec.rows[k][1]
                combos.append(rerun())
            rec.assign = lambda k: rec.rows[k][1]  # nuPlan's expression on the modelled machine
            machine = rerun()
            rec.assign = None
    if not keys:
        hinge: List[int] = []
        expected = stored
        runs = 1
    else:
        same_all = np.ones(n, dtype=bool)
        for k in names:
            for v in combos[1:]:
                same_all &= _same(v[k], combos[0][k], tolerances[k])
        hinge = np.flatnonzero(~same_all).tolist()
        for c in hinge:
            ok = any(all(_same(v[k][c], stored[k][c], tolerances[k]) for k in names) for v in combos)
            assert ok, (
                f"{label}: candidate {c}: NAVSIM's stored values are none of those the {len(keys)} ambiguous rows "
                f"give under any rounding: " + ", ".join(f"{k} {stored[k][c]}" for k in names)
            )
        expected = {k: np.array(stored[k], dtype=np.float64, copy=True) for k in names}
        for k in names:
            expected[k][hinge] = machine[k][hinge]
        runs = 2 + 2**m
    rederived = sorted(
        {int(c) for k in names for c in np.flatnonzero(~_same(expected[k], stored[k], tolerances[k]))} if keys else []
    )
    for k in names:
        bad = np.flatnonzero(~_same(got[k], expected[k], tolerances[k]))
        assert len(bad) == 0, (
            f"{label}: {k} differs on candidates {bad.tolist()} from NAVSIM on {arith.name} (e.g. #{bad[0]}: ours "
            f"{got[k][bad[0]]}, expected {expected[k][bad[0]]}, stored {stored[k][bad[0]]}; "
            f"{'re-derived' if bad[0] in hinge else 'stored value'})"
        )
    return EdgeReport(len(keys), hinge, rederived, runs, res)


class _NumpyWith(types.SimpleNamespace):
    """numpy, but with ``dot`` and ``linalg.norm`` of another platform (for the scorer's module, to simulate it)."""

    def __init__(self, arith: Arithmetic):
        super().__init__(dot=arith.dot, linalg=types.SimpleNamespace(norm=arith.norm))

    def __getattr__(self, name):
        return getattr(np, name)


def scorer_on(monkeypatch, arith: Arithmetic) -> None:
    """Make the scorer's own edge arithmetic (``collisions``' np.dot / np.linalg.norm) round like ``arith``."""
    monkeypatch.setattr(col, "np", _NumpyWith(arith))
