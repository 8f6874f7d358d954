"""A restricted unpickler for submission files: only trajectory classes, numpy arrays and plain builtins.

``pickle.load`` on an untrusted file can run arbitrary code (any importable callable can be named by a
GLOBAL opcode and called by REDUCE). :func:`safe_load` admits only the globals a NAVSIM v1.1 submission
needs and refuses any other, naming it, before anything is called:

* trajectory classes: ``navsim.common.dataclasses.Trajectory``, nuPlan's ``TrajectorySampling``
  (``nuplan.planning.simulation.trajectory.trajectory_sampling``), and this package's stand-ins
  (``navsim_drivedpo.common.dataclasses._Trajectory`` / ``_TrajectorySampling``).  When NAVSIM / nuPlan
  are not importable, their two classes load as inert placeholders (:class:`ForeignObject` subclasses
  that keep the pickled attributes and the class path), so a NAVSIM-made file can be checked anywhere;
* numpy array / dtype / scalar reconstruction (``numpy.core.multiarray._reconstruct``, ``numpy.ndarray``,
  ``numpy.dtype``, ``...multiarray.scalar``; ``numpy._core`` spellings of numpy 2), and ``_codecs.encode``
  (protocol-2 byte strings), ``copyreg._reconstructor`` (protocol 0/1 objects);
* data builtins: object, list, dict, tuple, set, frozenset, int, float, complex, str, bytes, bytearray, bool.

Nothing else (no ``os.system``, ``builtins.eval``, ``getattr``, ...).  The unpickler itself and
:class:`UnsafePickleError` live in :mod:`navsim_drivedpo.common.safe_pickle`; this module holds the allow-list.
"""

from __future__ import annotations

import importlib
import io
from typing import Any, Dict, Tuple

from ..common.safe_pickle import NUMPY_GLOBALS, RestrictedUnpickler, UnsafePickleError, resolve_global

__all__ = ["safe_load", "safe_loads", "ForeignObject", "ALLOWED_GLOBALS", "UnsafePickleError", "class_path"]

TRAJECTORY_CLASSES = {
    ("navsim.common.dataclasses", "Trajectory"),
    ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling"),
    ("navsim_drivedpo.common.dataclasses", "_Trajectory"),
    ("navsim_drivedpo.common.dataclasses", "_TrajectorySampling"),
    ("navsim_drivedpo.common.dataclasses", "Trajectory"),
    ("navsim_drivedpo.common.dataclasses", "TrajectorySampling"),
}
# numpy 2 dtype classes (numpy.dtypes.Float64DType, ...) are admitted by name pattern in _allowed
_NUMPY = NUMPY_GLOBALS
_MISC = {("_codecs", "encode"), ("copyreg", "_reconstructor")}
_BUILTINS = {
    "object",
    "list",
    "dict",
    "tuple",
    "set",
    "frozenset",
    "int",
    "float",
    "complex",
    "str",
    "bytes",
    "bytearray",
    "bool",
}
ALLOWED_GLOBALS = TRAJECTORY_CLASSES | _NUMPY | _MISC | {("builtins", b) for b in _BUILTINS}


class ForeignObject:
    """Placeholder for a NAVSIM / nuPlan class that is not importable here; keeps the pickled state."""

    _class_path = "?"

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slots state)
            d = dict(state[0] or {})
            d.update(state[1] or {})
            state = d
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state

    def __repr__(self) -> str:
        return f"<{self._class_path} (placeholder) {self.__dict__}>"


_PLACEHOLDERS: Dict[Tuple[str, str], type] = {}


def _placeholder(module: str, name: str) -> type:
    key = (module, name)
    if key not in _PLACEHOLDERS:
        _PLACEHOLDERS[key] = type(name, (ForeignObject,), {"_class_path": f"{module}.{name}", "__module__": __name__})
    return _PLACEHOLDERS[key]


def class_path(obj: Any) -> str:
    """The class path the object was pickled under (a placeholder reports the original one)."""
    if isinstance(obj, ForeignObject):
        return obj._class_path
    t = type(obj)
    return f"{t.__module__}.{t.__qualname__}"


def _allowed(module: str, name: str) -> bool:
    if module == "numpy.dtypes" and name.endswith("DType") and name.isidentifier():
        return True
    return (module, name) in ALLOWED_GLOBALS


def _refusal(module: str, name: str) -> str:
    return (
        f"refused global '{module}.{name}': a submission may only hold Trajectory / "
        "TrajectorySampling objects, numpy arrays and plain builtins"
    )


def _resolve(module: str, name: str) -> Any:
    if (module, name) in TRAJECTORY_CLASSES and not module.startswith("navsim_drivedpo"):
        try:
            return getattr(importlib.import_module(module), name)
        except Exception:
            return _placeholder(module, name)
    if module == "navsim_drivedpo.common.dataclasses":
        from ..common import dataclasses as nd

        return getattr(nd, name)
    return resolve_global(module, name)


def _unpickler(fh) -> RestrictedUnpickler:
    return RestrictedUnpickler(fh, _allowed, resolve=_resolve, message=_refusal)


def safe_loads(data: bytes) -> Any:
    return _unpickler(io.BytesIO(data)).load()


def safe_load(path: str) -> Any:
    """A submission pickle from a regular file of bounded size (a FIFO without a writer would hang ``open``)."""
    from ..common.bounded_io import read_regular_file
    from ..common.safe_pickle import MAX_PICKLE_BYTES

    data = read_regular_file(path, MAX_PICKLE_BYTES, lambda reason: UnsafePickleError(f"{path}: {reason}"))
    return safe_loads(data)
