"""argparse ``type=`` functions that refuse nonsense at parse time (issue 15): a count that must be positive, a
threshold that must be a finite number in a range. A refusal is argparse's one-line usage error, exit 2."""

from __future__ import annotations

import argparse
import math
from typing import Callable, Optional


def int_at_least(lo: int) -> Callable[[str], int]:
    """An integer >= ``lo`` (``positive_int`` = ``int_at_least(1)``)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    parse.__name__ = f"integer >= {lo}"
    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def finite_float(lo: Optional[float] = None, hi: Optional[float] = None) -> Callable[[str], float]:
    """A finite number (no nan / inf) within ``[lo, hi]``."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v

    parse.__name__ = "number"
    return parse
