"""Byte packing of one cache row (the sub-scores of N anchors of one scene), one :class:`Packing` per metric set.

Both packings are 3 bytes per anchor: a flags byte per anchor (``uint8[N]``), then a little-endian 16-bit word per
anchor (``<u2[N]``) holding EP quantised.

* ``v1.1`` (format of every cache written before metric sets existed, unchanged): flags bits 0-1 NC code, 2-3 DDC
  code, 4 DAC, 5 TTC, 6 C, bit 7 reserved = 0; word = ``round(EP·65535)``.
* ``v2`` (NAVSIM v2 one-stage sub-scores, 9 discrete bits): flags bits 0-1 NC code, 2-3 DDC code, 4 DAC, 5 TTC,
  6 LK, 7 HC; word bits 0-14 = ``round(EP·32767)``, bit 15 = TLC. Why this layout: the seven discrete v2 metrics
  take 9 bits (two 3-valued codes + five flags), so one of them must share the EP word; giving EP 15 bits keeps 3
  bytes per anchor (2.5 GB for navtrain × 8192) and bounds the EPDMS quantisation error by
  ``5/14 · 0.5/32767 ≈ 5.5e-6``, far inside the cache's promised 1e-3. 4 bytes per anchor (EP at 16 bits) would
  cost a third more disk and memory-map traffic for an error change of 2.7e-6.

A 2-bit code is an index into the metric's value set (0, 0.5, 1); a code of 3 is invalid. A 1-bit flag is 0 or 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

from ..scoring.metric_sets import SCORE_KEY, MetricSet, get_metric_set

#: numeric tolerance when snapping a float to its discrete set (values come from float32 pickles too)
SNAP_TOL = 1e-6
BYTES_PER_ANCHOR = 3


class PackError(ValueError):
    """Scores that cannot be packed (value outside its discrete set, non-finite, wrong shape)."""


@dataclass(frozen=True)
class Packing:
    """How one metric set's sub-scores are packed (see the module docstring).

    flag_bits: metric -> (bit, width) in the flags byte. word_bits: metric -> bit of a 1-bit flag stored in the EP
    word above EP. ep_bits / ep_scale: EP occupies bits ``[0, ep_bits)`` of the word as ``round(EP·ep_scale)``.
    """

    metric_set: MetricSet
    flag_bits: Dict[str, Tuple[int, int]]
    word_bits: Dict[str, int]
    ep_bits: int
    reserved_mask: int

    @property
    def ep_scale(self) -> int:
        return (1 << self.ep_bits) - 1

    @property
    def metrics(self) -> Tuple[str, ...]:
        return self.metric_set.names

    @property
    def discrete_values(self) -> Dict[str, Tuple[float, ...]]:
        return self.metric_set.discrete_values

    @property
    def score_bound(self) -> float:
        """Largest change of the set's score by the EP quantisation: EP weight / total weight · half a quantum."""
        ms = self.metric_set
        return ms.weights["ep"] / ms.total_weight * 0.5 / self.ep_scale

    def layout(self) -> Dict[str, Any]:
        """The layout record written into (and compared with) ``header.json``. v1.1's is the historical one."""
        flags = {
            m: {
                "bit": b,
                "width": w,
                "values": list(self.discrete_values[m]),
                "code": "index into values" if w == 2 else "0/1",
            }
            for m, (b, w) in self.flag_bits.items()
        }
        if self.metric_set.name == "v1.1":
            return {
                "row": "one row per scene, 3*N bytes: flags uint8[N] then ep <u2[N]",
                "bytes_per_anchor": BYTES_PER_ANCHOR,
                "flags": flags,
                "flags_reserved_mask": self.reserved_mask,
                "ep": {"dtype": "<u2", "scale": self.ep_scale, "quantisation": "round(ep * 65535)"},
                "pdms": self.metric_set.formula,
            }
        return {
            "row": "one row per scene, 3*N bytes: flags uint8[N] then word <u2[N] (ep in bits 0-14, tlc bit 15)",
            "bytes_per_anchor": BYTES_PER_ANCHOR,
            "metric_set": self.metric_set.name,
            "flags": flags,
            "flags_reserved_mask": self.reserved_mask,
            "word": {
                "dtype": "<u2",
                "ep": {
                    "bits": [0, self.ep_bits],
                    "scale": self.ep_scale,
                    "quantisation": f"round(ep * {self.ep_scale})",
                },
                "flags": {
                    m: {"bit": b, "width": 1, "values": list(self.discrete_values[m])}
                    for m, b in self.word_bits.items()
                },
            },
            "score": {"name": self.metric_set.score_name, "formula": self.metric_set.formula},
        }

    # ------------------------------------------------------------------------------------------- packing
    def _codes(self, name: str, v: np.ndarray) -> np.ndarray:
        vals = np.asarray(self.discrete_values[name])
        d = np.abs(v[:, None] - vals[None, :])
        code = np.argmin(d, axis=1)
        ok = d[np.arange(len(v)), code] <= SNAP_TOL
        if not np.all(ok):
            i = int(np.argmin(ok))
            raise PackError(
                f"{name.upper()} value {float(v[i])!r} at anchor {i} is not one of {list(self.discrete_values[name])}"
            )
        return code.astype(np.uint16)

    @staticmethod
    def _metric(scores: Any, name: str, n: Optional[int]) -> np.ndarray:
        if isinstance(scores, Mapping):
            if name not in scores:
                raise PackError(f"{name.upper()} missing (got {sorted(map(str, scores))})")
            v = scores[name]
        else:
            if not hasattr(scores, name):
                raise PackError(f"{name.upper()} missing from the score result ({type(scores).__name__})")
            v = getattr(scores, name)
        v = np.asarray(v)
        if v.dtype.kind not in "fiub":
            raise PackError(f"{name.upper()} has non-numeric dtype {v.dtype}")
        v = v.astype(np.float64)
        if v.ndim != 1 or (n is not None and len(v) != n):
            raise PackError(f"{name.upper()} has shape {tuple(np.shape(v))}, expected ({n if n is not None else 'N'},)")
        if not np.all(np.isfinite(v)):
            i = int(np.argmin(np.isfinite(v)))
            raise PackError(f"{name.upper()} has a non-finite value at anchor {i}")
        return v

    def pack(self, scores: Any, n: Optional[int] = None) -> bytes:
        """Pack the set's sub-scores of N anchors into one ``3·N``-byte row.

        scores: an object with attributes (or a mapping with keys) of the set's metric names, each (N,) numeric.
        Discrete metrics must lie within 1e-6 of their value sets; EP within [-1e-6, 1 + 1e-6] (clipped to [0, 1]).
        Raises :class:`PackError` naming the metric, the anchor and the value otherwise."""
        v = {m: self._metric(scores, m, n) for m in self.metrics}
        n = len(v[self.metrics[0]])
        for m in self.metrics:
            if len(v[m]) != n:
                raise PackError(f"{m.upper()} has {len(v[m])} values, {self.metrics[0].upper()} has {n}")
        flags = np.zeros(n, np.uint8)
        for m, (bit, _) in self.flag_bits.items():
            flags |= (self._codes(m, v[m]) << bit).astype(np.uint8)
        ep = v["ep"]
        if np.any(ep < -SNAP_TOL) or np.any(ep > 1 + SNAP_TOL):
            i = int(np.argmax((ep < -SNAP_TOL) | (ep > 1 + SNAP_TOL)))
            raise PackError(f"EP value {float(ep[i])!r} at anchor {i} is outside [0, 1]")
        word = np.rint(np.clip(ep, 0.0, 1.0) * self.ep_scale).astype(np.uint16)
        for m, bit in self.word_bits.items():
            word |= (self._codes(m, v[m]) << bit).astype(np.uint16)
        return flags.tobytes() + word.astype("<u2").tobytes()

    @staticmethod
    def split(row: np.ndarray, n: int) -> Tuple[np.ndarray, np.ndarray]:
        """(flags uint8 (N,), word uint16 (N,)) views of one packed row (uint8 (3N,))."""
        return row[:n], row[n : 3 * n].view("<u2")

    def invalid(self, flags: np.ndarray) -> np.ndarray:
        """Boolean mask of flag bytes no valid packing produces (reserved bit set or a 2-bit code of 3)."""
        f = np.asarray(flags, np.uint8)
        bad = (f & self.reserved_mask) != 0
        for bit, width in self.flag_bits.values():
            if width == 2:
                bad |= ((f >> bit) & 0x03) == 0x03
        return bad

    def unpack(self, flags: np.ndarray, word: np.ndarray, dtype=np.float64) -> Dict[str, np.ndarray]:
        """Decode packed arrays (any shape, the same for both) into the set's metrics and its score, as ``dtype``.

        Keys: the metric names, the score name (``pdms`` / ``epdms``) and, for v2, ``pdms`` = the EPDMS as well:
        ``pdms`` is always the score the cache ranks anchors by, the key every training target reads."""
        f = np.asarray(flags, np.uint8)
        w = np.asarray(word, np.uint16)
        out: Dict[str, np.ndarray] = {}
        for m, (bit, width) in self.flag_bits.items():
            code = (f >> bit) & ((1 << width) - 1)
            vals = np.asarray(self.discrete_values[m], np.float64)
            out[m] = vals[np.minimum(code, len(vals) - 1)]
        for m, bit in self.word_bits.items():
            out[m] = np.asarray(self.discrete_values[m], np.float64)[(w >> bit) & 1]
        out["ep"] = np.asarray(w & self.ep_scale, np.float64) / self.ep_scale
        score = self.metric_set.score(out)
        res = {m: out[m].astype(dtype, copy=False) for m in self.metrics}
        res[self.metric_set.score_name] = np.asarray(score).astype(dtype, copy=False)
        res[SCORE_KEY] = res[self.metric_set.score_name]
        return res


PACKING_V1_1 = Packing(
    metric_set=get_metric_set("v1.1"),
    flag_bits={"nc": (0, 2), "ddc": (2, 2), "dac": (4, 1), "ttc": (5, 1), "c": (6, 1)},
    word_bits={},
    ep_bits=16,
    reserved_mask=0x80,
)

PACKING_V2 = Packing(
    metric_set=get_metric_set("v2"),
    flag_bits={"nc": (0, 2), "ddc": (2, 2), "dac": (4, 1), "ttc": (5, 1), "lk": (6, 1), "hc": (7, 1)},
    word_bits={"tlc": 15},
    ep_bits=15,
    reserved_mask=0x00,
)

PACKINGS: Dict[str, Packing] = {"v1.1": PACKING_V1_1, "v2": PACKING_V2}


def packing_for(metric_set: Any = None) -> Packing:
    """The :class:`Packing` of a metric set (name or :class:`MetricSet`; None = v1.1)."""
    return PACKINGS[get_metric_set(metric_set).name]


def header_metric_set(header: Mapping[str, Any]) -> str:
    """The metric set a cache header was written for: its ``metric_set`` field, absent (every v1.1 cache) = v1.1."""
    return get_metric_set(header.get("metric_set")).name
