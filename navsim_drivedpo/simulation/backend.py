"""Compute backend of the scorer's hot loops, ``"numpy"`` (the reference) or ``"numba"`` (fused compiled kernels),
chosen here and nowhere else.

The numba kernels (``simulation/kernels.py``, ``scoring/kernels.py``) compute the same numbers as the numpy path
operation by operation; they are used by default when numba is importable (the ``fast`` extra). The environment
variable ``DRIVEDPO_BACKEND`` (``numpy`` or ``numba``) overrides the default; an explicit ``backend=`` argument
overrides both. See docs/pdm_scorer.md ("Backends").

Every stage whose work has both forms (stage A, the simulation, the map raster, the ego areas, the contact
search, DDC, progress, comfort, v2's TLC / LK / HC / EC) declares them as one :class:`Stage`: a numpy namespace
and a compiled namespace with the same functions. The name resolved once per scoring call
(:func:`resolve_backend`) selects the namespace of every stage.
"""

from __future__ import annotations

import importlib.util
import os
from functools import lru_cache
from typing import Optional

BACKENDS = ("numpy", "numba")
ENV_VAR = "DRIVEDPO_BACKEND"


@lru_cache(maxsize=1)
def numba_available() -> bool:
    """True when numba can be imported (checked without importing it)."""
    return importlib.util.find_spec("numba") is not None


def resolve_backend(backend: Optional[str] = None) -> str:
    """The backend to use: ``backend`` when given, else $DRIVEDPO_BACKEND, else numba when installed, else numpy."""
    source = "backend argument"
    name = backend
    if name is None:
        name, source = os.environ.get(ENV_VAR) or None, f"${ENV_VAR}"
    if name is None:
        return "numba" if numba_available() else "numpy"
    name = str(name).strip().lower()
    if name not in BACKENDS:
        raise ValueError(f"{source}: unknown scorer backend {name!r}; expected one of {', '.join(BACKENDS)}")
    if name == "numba" and not numba_available():
        raise ValueError(
            f"{source}: backend 'numba' requested but numba is not installed "
            "(pip install 'navsim-drivedpo[fast]', or use backend 'numpy')"
        )
    return name


class Stage:
    """One stage of the scorer behind one interface: its numpy implementation and its compiled one, two
    namespaces (classes of static functions, or modules) with the same function names and results.

    ``stage(backend)`` is the namespace of the backend :func:`resolve_backend` picks; call sites call its
    functions and never test the backend's name. A compiled namespace imports its numba kernels inside its
    functions, so the numpy backend never imports numba."""

    def __init__(self, name: str, numpy: object, numba: object):
        self.name = name
        self._impl = {"numpy": numpy, "numba": numba}

    def __call__(self, backend: Optional[str] = None) -> object:
        return self._impl[resolve_backend(backend)]

    def __repr__(self) -> str:
        return f"Stage({self.name!r})"
