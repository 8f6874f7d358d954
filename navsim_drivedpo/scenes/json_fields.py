"""Checked reads of fields of a parsed JSON document (the ``pdm-scene/1`` importer, scenes/scene_json.py): each
reader checks presence, type, finiteness and range and raises :class:`SceneFormatError` naming the file, the
field path and the reason."""

from __future__ import annotations

import math
from typing import List

import numpy as np

from ..common.errors import SceneFormatError


def get_field(path, d, key, typ, where, lo=None, hi=None, optional=False, default=None):
    """``d[key]`` checked: present (unless ``optional``), of type ``typ`` (``float``: any JSON number, finite),
    within ``[lo, hi]`` for numbers; :class:`SceneFormatError` naming ``where + key`` otherwise."""
    field = f"{where}{key}"
    if not isinstance(d, dict):
        raise SceneFormatError(path, where.rstrip(".") or "<root>", f"expected an object, got {_tname(d)}")
    if key not in d or (optional and d[key] is None):  # an optional field may also be null
        if optional:
            return default
        raise SceneFormatError(path, field, "missing")
    return check_value(path, d[key], field, typ, lo, hi)


def _tname(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), type(v).__name__
    )


def check_value(path, v, field, typ, lo=None, hi=None):
    if typ is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneFormatError(path, field, f"expected a number, got {_tname(v)}")
        try:
            v = float(v)
        except OverflowError:
            raise SceneFormatError(path, field, "number out of range") from None
        if not math.isfinite(v):
            raise SceneFormatError(path, field, "non-finite value")
    elif typ is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneFormatError(path, field, f"expected an integer, got {_tname(v)}")
    elif typ is str:
        if not isinstance(v, str):
            raise SceneFormatError(path, field, f"expected a string, got {_tname(v)}")
    elif not isinstance(v, typ):
        want = {dict: "an object", list: "a list"}.get(typ, typ.__name__)
        raise SceneFormatError(path, field, f"expected {want}, got {_tname(v)}")
    if lo is not None and v < lo:
        raise SceneFormatError(path, field, f"{v} is below the minimum {lo}")
    if hi is not None and v > hi:
        raise SceneFormatError(path, field, f"{v} is above the maximum {hi}")
    return v


def str_list(path, v, field) -> List[str]:
    check_value(path, v, field, list)
    return [check_value(path, x, f"{field}[{i}]", str) for i, x in enumerate(v)]


def float_array(path, value, field, width=None, min_len=1, bounds=None) -> np.ndarray:
    """A (>= min_len, width) float array of a list of number lists; ``bounds`` = per-column max |value|."""
    check_value(path, value, field, list)
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise SceneFormatError(path, f"{field}[{i}]", f"expected a list of numbers, got {_tname(row)}")
        if width is not None and len(row) != width:
            raise SceneFormatError(path, f"{field}[{i}]", f"expected {width} numbers, got {len(row)}")
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise SceneFormatError(path, f"{field}[{i}][{j}]", f"expected a number, got {_tname(x)}")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise SceneFormatError(path, field, "not a numeric array (rows of different lengths?)") from None
    if a.ndim != 2 or (width is not None and a.shape[1] != width) or len(a) < min_len:
        raise SceneFormatError(path, field, f"expected shape (>= {min_len}, {width}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise SceneFormatError(path, f"{field}[{bad[0]}][{bad[1]}]", "non-finite value (NaN/inf)")
    if bounds is not None:
        for j, lim in enumerate(bounds):
            if lim is not None and len(a) and np.abs(a[:, j]).max() > lim:
                i = int(np.argmax(np.abs(a[:, j])))
                raise SceneFormatError(path, f"{field}[{i}][{j}]", f"{a[i, j]} is beyond +-{lim}")
    return a


def opt_str(path, d, key, default: str) -> str:
    v = get_field(path, d, key, str, "", optional=True, default=None)
    return default if v is None else v
