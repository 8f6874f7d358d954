"""The two metric sets a score can be computed in: NAVSIM v1.1's PDMS and NAVSIM v2's EPDMS; the one home of both.

Everything a metric set is lives here and nowhere else: the metric names (ours and NAVSIM's ``PDMResults`` field
names, which are also the GTRS pickle keys and the score-CSV columns), NAVSIM's column order, the short names of
the tables, the value set of each discrete metric, which metrics multiply and which are averaged with which
weight (in NAVSIM's order), the optional weighted metrics (v2's EC), the score's name, label and formula, the
safety threshold :data:`TAU`, and the one function that computes the score (:meth:`MetricSet.score`, driven by
that data). Everything that scores, stores, reads or reports per-anchor scores (scorers, caches, training
targets, losses, evaluation tables, experiments) takes a :class:`MetricSet` from :func:`get_metric_set`.

* ``v1.1`` (the default, the paper's): ``PDMS = NC·DAC·(5·EP + 5·TTC + 2·C)/12``; DDC is computed and stored but
  weighs 0 (NAVSIM adds its ``ddc · 0`` term, so a NaN DDC makes the score NaN, as there).
* ``v2`` (NAVSIM v2.x, one-stage): ``EPDMS = NC·DAC·TLC·DDC·(5·EP + 5·TTC + 2·LK + 2·HC)/14``, with TLC
  traffic-light compliance, DDC driving-direction compliance (multiplicative in v2), LK lane keeping, HC history
  comfort. NAVSIM's two-frame extended comfort (EC, weight 2) is not a property of one scene and one anchor: it
  compares the trajectory with the one driven a frame earlier, so NAVSIM computes it only where a previous frame
  exists (the one-stage script's ``compute_final_scores``, the two-stage aggregation) and leaves it out of the
  score elsewhere. Per-anchor scores (caches, targets) are therefore one-stage; EC is optional in a score result
  and never stored.

Floating-point order (bit-exact with NAVSIM's aggregation; the parity tests hold it): the multiplicative metrics
are multiplied left to right in NAVSIM's ``MultiMetricIndex`` order, the weighted terms ``metric · weight`` are
added left to right in ``WeightedMetricIndex`` order (the weight-0 ones too, where given), an optional metric adds
``value · weight`` to the sum and ``weight`` to the total weight where it is not NaN (``0 · 0`` elsewhere), the
sum is divided by the total weight, then multiplied by the product.

The score's key: a set's score is called ``score`` in our results (scorer results, NAVSIM's CSV column in both
sets). Per-anchor score rows (``PDMSCache.get``, score sources) carry it under :data:`SCORE_KEY` as well as under
its set's own name (``pdms`` / ``epdms``), and training targets under :data:`SCORE_TARGET` (``score_pdms``, the
on-disk name in NAVSIM feature caches of both sets: kept so that cached targets stay readable, documented here as
the one mapping).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Tuple

__all__ = [
    "MetricSet",
    "METRIC_SETS",
    "DEFAULT_METRIC_SET",
    "get_metric_set",
    "V1_1",
    "V2",
    "TAU",
    "SCORE_COLUMN",
    "SCORE_KEY",
    "SCORE_TARGET",
]

#: the safety threshold of both sets: an anchor whose score (PDMS / EPDMS) is below it is "unsafe" (Safety DPO's
#: tau, eligible as the rejected anchor; the cache statistics' and the ablation's ``unsafe`` share)
TAU: float = 0.3
#: NAVSIM's CSV column (and our score results' field) of the set's score, in both sets
SCORE_COLUMN = "score"
#: key of the set's score in per-anchor score rows (cache rows, score sources), in both sets; the row also carries
#: it under the set's own :attr:`MetricSet.score_name`
SCORE_KEY = "pdms"
#: training-target key of the set's score, in both sets (the name NAVSIM's feature caches store on disk)
SCORE_TARGET = "score_" + SCORE_KEY


def _arr(x: Any) -> Any:
    if isinstance(x, (list, tuple)):
        import numpy as np

        return np.asarray(x)
    return x


@dataclass(frozen=True)
class MetricSet:
    """Names, order, value sets, weights and formula of one metric set (see the module docstring).

    name: ``"v1.1"`` / ``"v2"``. names: our metric names in storage / report order. navsim_names: our name ->
    NAVSIM ``PDMResults`` field (also the GTRS pickle key and the score-CSV column). results_order: our names in
    NAVSIM's ``PDMResults`` field order (the CSV's column order before the optional metrics and the score).
    discrete_values: allowed values of each discrete metric (EP is the only continuous one). multipliers:
    multiplied, in NAVSIM's order. weights: averaged metrics and weights, in NAVSIM's summation order (weight 0:
    computed, added as ``x · 0`` where given, not a score input). score_name: what the score is called in keys
    (``pdms`` / ``epdms``); score_label: in tables (``PDMS`` / ``EPDMS``). optional: metrics a score result may
    carry that are neither stored nor required (v2's EC) -> NAVSIM name; optional_weights: their weight where a
    result has them (EC: 2). average_row: the token of NAVSIM's average row in the one-stage CSV.
    """

    name: str
    names: Tuple[str, ...]
    navsim_names: Dict[str, str]
    results_order: Tuple[str, ...]
    discrete_values: Dict[str, Tuple[float, ...]]
    multipliers: Tuple[str, ...]
    weights: Dict[str, float]
    score_name: str
    score_label: str
    average_row: str
    optional: Dict[str, str] = field(default_factory=dict)
    optional_weights: Dict[str, float] = field(default_factory=dict)

    @property
    def total_weight(self) -> float:
        """Sum of the weights without the optional metrics (v1.1: 12, v2: 14)."""
        return float(sum(self.weights.values()))

    @property
    def weighted(self) -> Tuple[str, ...]:
        """The weighted metrics with a non-zero weight, in summation order."""
        return tuple(m for m, w in self.weights.items() if w != 0.0)

    @property
    def score_inputs(self) -> Tuple[str, ...]:
        """The metrics the score depends on (multipliers, then weighted ones with a non-zero weight)."""
        return self.multipliers + self.weighted

    @property
    def reported(self) -> Tuple[str, ...]:
        """The score inputs in NAVSIM's column order: the metrics of the experiment tables (v1.1: NC, DAC, EP, TTC,
        C)."""
        return tuple(m for m in self.results_order if m in self.score_inputs)

    @property
    def formula(self) -> str:
        """The score formula in our metric names (written into cache headers), e.g.
        ``nc * dac * (5 * ep + 5 * ttc + 2 * c) / 12``."""
        terms = " + ".join(f"{self.weights[m]:g} * {m}" for m in self.weighted)
        return f"{' * '.join(self.multipliers)} * ({terms}) / {self.total_weight:g}"

    @property
    def formula_label(self) -> str:
        """The formula in short names, with the optional metrics in brackets (error messages, docs), e.g.
        ``NC*DAC*TLC*DDC*(5EP+5TTC+2LK+2HC[+2EC])/(14[+2])``."""
        terms = "+".join(f"{self.weights[m]:g}{self.short_name(m)}" for m in self.weighted)
        opt = "".join(f"[+{w:g}{self.short_name(m)}]" for m, w in self.optional_weights.items())
        total = f"{self.total_weight:g}"
        if self.optional_weights:
            total = "(" + total + "".join(f"[+{w:g}]" for w in self.optional_weights.values()) + ")"
        return f"{'*'.join(self.short_name(m) for m in self.multipliers)}*({terms}{opt})/{total}"

    def short_name(self, metric: str) -> str:
        """Table label of a metric (``nc`` -> ``NC``) or of the score (:data:`SCORE_COLUMN` -> ``PDMS`` / ``EPDMS``)."""
        return self.score_label if metric == SCORE_COLUMN else metric.upper()

    @property
    def navsim_columns(self) -> Tuple[str, ...]:
        """NAVSIM's metric columns of the one-stage score CSV, in its order: the ``PDMResults`` fields, the optional
        metrics, ``score``."""
        return tuple(self.navsim_names[m] for m in self.results_order) + tuple(self.optional.values()) + (SCORE_COLUMN,)

    @property
    def field_of_column(self) -> Dict[str, str]:
        """NAVSIM column -> our name (score-result field) for every column of :attr:`navsim_columns`."""
        out = {self.navsim_names[m]: m for m in self.results_order}
        out.update({v: k for k, v in self.optional.items()})
        out[SCORE_COLUMN] = SCORE_COLUMN
        return out

    @property
    def column_short_names(self) -> Dict[str, str]:
        """NAVSIM column -> table label, for every column of :attr:`navsim_columns`."""
        return {c: self.short_name(f) for c, f in self.field_of_column.items()}

    def score(self, values: Mapping[str, Any]) -> Any:
        """The set's score from sub-scores, in NAVSIM's floating-point order (module docstring); THE score formula.

        values: our metric names -> numpy arrays, torch tensors or floats (broadcasting; lists become arrays).
        Weight-0 metrics that are missing (or None) are skipped; optional metrics (v2's EC), where given, count
        where they are not NaN (numpy / floats only)."""
        prod = None
        for m in self.multipliers:
            v = _arr(values[m])
            prod = v if prod is None else prod * v
        weighted = None
        for m, w in self.weights.items():
            if w == 0.0 and values.get(m) is None:
                continue
            term = _arr(values[m]) * w
            weighted = term if weighted is None else weighted + term
        total: Any = self.total_weight
        for m, w in self.optional_weights.items():
            if values.get(m) is None:
                continue
            import numpy as np

            v = np.asarray(values[m], dtype=np.float64)
            have = ~np.isnan(v)
            wv = np.where(have, w, 0.0)
            weighted = weighted + np.where(have, v, 0.0) * wv
            total = total + wv
        return prod * (weighted / total)


V1_1_NAME = "v1.1"
V2_NAME = "v2"

V1_1 = MetricSet(
    name=V1_1_NAME,
    names=("nc", "dac", "ddc", "ep", "ttc", "c"),
    navsim_names={
        "nc": "no_at_fault_collisions",
        "dac": "drivable_area_compliance",
        "ddc": "driving_direction_compliance",
        "ep": "ego_progress",
        "ttc": "time_to_collision_within_bound",
        "c": "comfort",
    },
    # NAVSIM v1.1 PDMResults field order (run_pdm_score.py's CSV columns, before score)
    results_order=("nc", "dac", "ep", "ttc", "c", "ddc"),
    discrete_values={
        "nc": (0.0, 0.5, 1.0),
        "dac": (0.0, 1.0),
        "ddc": (0.0, 0.5, 1.0),
        "ttc": (0.0, 1.0),
        "c": (0.0, 1.0),
    },
    # NAVSIM v1.1 MultiMetricIndex order: NO_COLLISION, DRIVABLE_AREA (DRIVING_DIRECTION is not multiplicative)
    multipliers=("nc", "dac"),
    # WeightedMetricIndex order: PROGRESS, TTC, COMFORTABLE, DRIVING_DIRECTION (weight 0)
    weights={"ep": 5.0, "ttc": 5.0, "c": 2.0, "ddc": 0.0},
    score_name="pdms",
    score_label="PDMS",
    average_row="average",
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
    # NAVSIM v2 PDMResults field order (run_pdm_score_one_stage.py's CSV columns, before EC and score)
    results_order=("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc"),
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
    # WeightedMetricIndex order: PROGRESS, TTC, LANE_KEEPING, HISTORY_COMFORT (TWO_FRAME_EXTENDED_COMFORT: optional)
    weights={"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0},
    score_name="epdms",
    score_label="EPDMS",
    average_row="average_all_frames",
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
