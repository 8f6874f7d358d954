"""Compute backend of the scorer's hot loops: ``"numpy"`` (the reference) or ``"numba"`` (fused compiled kernels).

The numba kernels (``simulation/kernels.py``, ``scoring/kernels.py``) compute the same numbers as the numpy path
operation by operation; they are used by default when numba is importable (the ``fast`` extra). The environment
variable ``DRIVEDPO_BACKEND`` (``numpy`` or ``numba``) overrides the default; an explicit ``backend=`` argument
overrides both. See docs/pdm_scorer.md ("Backends").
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
