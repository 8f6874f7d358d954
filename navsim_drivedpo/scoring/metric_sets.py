"""The two metric sets a score can be computed in: NAVSIM v1.1's PDMS and NAVSIM v2's EPDMS.

One home for what differs between them: metric names (ours and NAVSIM's ``PDMResults`` field names), the value
set of each discrete metric, which metrics multiply and which are averaged with which weight, and the score
formula. Everything that stores, reads or reports per-anchor scores (caches, training targets, evaluation
tables) takes a :class:`MetricSet` from :func:`get_metric_set` instead of hard-coding v1.1's six metrics.

* ``v1.1`` (the default, the paper's): ``PDMS = NC·DAC·(5·EP + 5·TTC + 2·C)/12``; DDC is computed and stored but
  weighs 0. Its constants live in :mod:`.metrics`, unchanged, so v1.1 stays bit-identical.
* ``v2`` (NAVSIM v2.x, one-stage): ``EPDMS = NC·DAC·TLC·DDC·(5·EP + 5·TTC + 2·LK + 2·HC)/14``, with TLC
  traffic-light compliance, DDC driving-direction compliance (multiplicative in v2), LK lane keeping, HC history
  comfort. NAVSIM's two-frame extended comfort (EC, weight 2) is not a property of one scene and one anchor: it
  compares the trajectory with the one driven a frame earlier, so NAVSIM computes it only between the two stages
  of its two-stage evaluation and leaves it out of the one-stage score. Per-anchor scores (caches, targets) are
  therefore one-stage; EC is optional in a score result and never stored.

Floating-point order (for bit-exactness with NAVSIM's ``PDMScorer._aggregate_pdm_scores``): the multiplicative
metrics are multiplied left to right in NAVSIM's ``MultiMetricIndex`` order, the weighted sum is accumulated left
to right in ``WeightedMetricIndex`` order, then divided by the total weight, then multiplied.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Tuple

from . import metrics as _v11

__all__ = ["MetricSet", "METRIC_SETS", "DEFAULT_METRIC_SET", "get_metric_set", "V1_1", "V2"]


@dataclass(frozen=True)
class MetricSet:
    """Names, value sets, weights and formula of one metric set (see the module docstring).

    names: our metric names in storage / report order. navsim_names: our name -> NAVSIM ``PDMResults`` field (also
    the GTRS pickle key and the score-CSV column). discrete_values: allowed values of each discrete metric (EP is
    the only continuous one). multipliers: multiplied, in NAVSIM's order. weights: averaged metrics and weights, in
    NAVSIM's summation order. score_name: what the score is called (``pdms`` / ``epdms``); the score CSV column is
    NAVSIM's ``score`` in both. optional: metrics a score result may carry that are neither stored nor scored
    (v2's EC, see the module docstring); optional_weights: their weight where a result has them (EC: 2).
    """

    name: str
    names: Tuple[str, ...]
    navsim_names: Dict[str, str]
    discrete_values: Dict[str, Tuple[float, ...]]
    multipliers: Tuple[str, ...]
    weights: Dict[str, float]
    score_name: str
    formula: str
    optional: Dict[str, str] = field(default_factory=dict)
    optional_weights: Dict[str, float] = field(default_factory=dict)

    @property
    def total_weight(self) -> float:
        return float(sum(self.weights.values()))

    @property
    def score_inputs(self) -> Tuple[str, ...]:
        """The metrics the score depends on (multipliers, then weighted ones with a non-zero weight)."""
        return self.multipliers + tuple(m for m, w in self.weights.items() if w != 0.0)

    def short_name(self, metric: str) -> str:
        return metric.upper()

    def score(self, values: Mapping[str, Any]) -> Any:
        """The set's score from sub-scores (numpy arrays, torch tensors or floats; broadcasting), in NAVSIM's
        floating-point order. ``values`` maps our metric names to values (missing weight-0 metrics are skipped)."""
        if self.name == V1_1_NAME:
            ddc = values.get("ddc") if isinstance(values, Mapping) else None
            return _v11.pdms(values["nc"], values["dac"], values["ep"], values["ttc"], values["c"], ddc)
        prod = None
        for m in self.multipliers:
            prod = values[m] if prod is None else prod * values[m]
        weighted = None
        for m, w in self.weights.items():
            if w == 0.0 and m not in values:
                continue
            term = values[m] * w
            weighted = term if weighted is None else weighted + term
        return prod * (weighted / self.total_weight)


V1_1_NAME = "v1.1"
V2_NAME = "v2"

V1_1 = MetricSet(
    name=V1_1_NAME,
    names=_v11.NAMES,
    navsim_names=dict(_v11.NAVSIM_NAMES),
    discrete_values={
        "nc": (0.0, 0.5, 1.0),
        "dac": (0.0, 1.0),
        "ddc": (0.0, 0.5, 1.0),
        "ttc": (0.0, 1.0),
        "c": (0.0, 1.0),
    },
    multipliers=_v11.MULTIPLIERS,
    weights=dict(_v11.WEIGHTS),
    score_name="pdms",
    formula=_v11.FORMULA,
)

V2 = MetricSet(
    name=V2_NAME,
    names=("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc"),
    navsim_names={
        "nc": "no_at_fault_collisions",
        "dac": "drivable_area_compliance",
        "ddc": "driving_direction_compliance",
        "tlc": "traffic_light_compliance",
        "ep": "ego_progress",
        "ttc": "time_to_collision_within_bound",
        "lk": "lane_keeping",
        "hc": "history_comfort",
    },
    discrete_values={
        "nc": (0.0, 0.5, 1.0),
        "dac": (0.0, 1.0),
        "ddc": (0.0, 0.5, 1.0),
        "tlc": (0.0, 1.0),
        "ttc": (0.0, 1.0),
        "lk": (0.0, 1.0),
        "hc": (0.0, 1.0),
    },
    # NAVSIM v2 MultiMetricIndex order: NO_COLLISION, DRIVABLE_AREA, TRAFFIC_LIGHT_COMPLIANCE, DRIVING_DIRECTION
    multipliers=("nc", "dac", "tlc", "ddc"),
    # WeightedMetricIndex order: PROGRESS, TTC, LANE_KEEPING, HISTORY_COMFORT (TWO_FRAME_EXTENDED_COMFORT excluded)
    weights={"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0},
    score_name="epdms",
    formula="nc * dac * tlc * ddc * (5 * ep + 5 * ttc + 2 * lk + 2 * hc) / 14",
    optional={"ec": "two_frame_extended_comfort"},
    optional_weights={"ec": 2.0},  # WeightedMetricIndex.TWO_FRAME_EXTENDED_COMFORT, after HC
)

METRIC_SETS: Dict[str, MetricSet] = {V1_1_NAME: V1_1, V2_NAME: V2}
DEFAULT_METRIC_SET = V1_1_NAME


def get_metric_set(name: Any = None) -> MetricSet:
    """The :class:`MetricSet` called ``name`` (``"v1.1"`` or ``"v2"``; None = the default v1.1; a MetricSet is
    returned as is). Raises ValueError naming the allowed names."""
    if name is None:
        return METRIC_SETS[DEFAULT_METRIC_SET]
    if isinstance(name, MetricSet):
        return name
    key = str(name).strip().lower()
    if key in ("1.1", "v1", "v1.1"):
        key = V1_1_NAME
    elif key in ("2", "v2", "v2.2"):
        key = V2_NAME
    if key not in METRIC_SETS:
        raise ValueError(f"metric set {name!r} is not one of {sorted(METRIC_SETS)}")
    return METRIC_SETS[key]
