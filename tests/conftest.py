import os
import sys

import pytest


def _use_navsim_checkouts() -> bool:
    """``DRIVEDPO_NAVSIM_ROOT`` (and ``DRIVEDPO_NUPLAN_ROOT``, when nuplan-devkit is not installed) = the folders
    that contain ``navsim/`` and ``nuplan/``: put them first on ``sys.path`` so that the suite runs against the
    real NAVSIM v1.1 classes. Returns whether a NAVSIM root was given."""
    roots = [os.environ.get("DRIVEDPO_NAVSIM_ROOT", ""), os.environ.get("DRIVEDPO_NUPLAN_ROOT", "")]
    for root in roots:
        if root:
            if not os.path.isdir(root):
                raise pytest.UsageError(f"{root}: not a folder (DRIVEDPO_NAVSIM_ROOT / DRIVEDPO_NUPLAN_ROOT)")
            if os.path.abspath(root) not in sys.path:
                sys.path.insert(0, os.path.abspath(root))
                parts = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
                os.environ["PYTHONPATH"] = os.pathsep.join([os.path.abspath(root)] + parts)  # and subprocesses
    return bool(roots[0])


# The suite uses navsim_drivedpo's stand-in classes unless NAVSIM is asked for: DRIVEDPO_NAVSIM_ROOT=<folder with
# navsim/> (and DRIVEDPO_NUPLAN_ROOT), or DRIVEDPO_NO_NAVSIM=0 with NAVSIM installed. Then the real NAVSIM / nuPlan
# classes are imported (a broken NAVSIM install fails loudly), and the tests marked `navsim` run.
if _use_navsim_checkouts():
    os.environ.setdefault("DRIVEDPO_NO_NAVSIM", "0")
os.environ.setdefault("DRIVEDPO_NO_NAVSIM", "1")

# tests/ holds modules that worker processes import by name (fault_injection.py: the fake scorers the cache tests
# pass as --scorer fault_injection:...; the package has no test code): on sys.path here (spawn and forkserver
# workers inherit it) and on PYTHONPATH for subprocesses and Ray workers.
_TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
if _TESTS_DIR not in sys.path:
    sys.path.append(_TESTS_DIR)
if _TESTS_DIR not in os.environ.get("PYTHONPATH", "").split(os.pathsep):
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (os.environ.get("PYTHONPATH", ""), _TESTS_DIR) if p)


@pytest.fixture
def hide_navsim(monkeypatch):
    """NAVSIM and nuPlan not importable for one test, also where they are (DRIVEDPO_NAVSIM_ROOT): every loaded
    ``navsim`` / ``nuplan`` module is masked in ``sys.modules``, so an import of them raises ModuleNotFoundError."""
    for name in [m for m in sys.modules if m.split(".")[0] in ("navsim", "nuplan")] + ["navsim", "nuplan"]:
        monkeypatch.setitem(sys.modules, name, None)


def shared_data_file(name: str):
    """A file of the workplace's public reference data: $DRIVEDPO_SHARED_DATA, ../shared/data next to the
    checkout, or /work/shared/data (where CI clones elsewhere). None when absent."""
    dirs = [
        os.environ.get("DRIVEDPO_SHARED_DATA", ""),
        os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data"),
        "/work/shared/data",
    ]
    for d in dirs:
        if d and os.path.exists(os.path.join(d, name)):
            return os.path.join(d, name)
    return None


@pytest.fixture(scope="session")
def vocab_8192_path():
    p = shared_data_file("navtrain_vocab_8192.npy")
    if p is None:
        pytest.skip(
            "public vocabulary navtrain_vocab_8192.npy not found (../shared/data, /work/shared/data or "
            "$DRIVEDPO_SHARED_DATA)"
        )
    return p


@pytest.fixture(scope="session")
def synthetic_suite(tmp_path_factory):
    """``synthetic_suite(n, seed, **kwargs) -> folder``: the suite of ``generate_suite(folder, n, seed, **kwargs)``,
    generated once per test session for each distinct set of arguments and shared by every test that asks for the
    same one. The folder is shared: a test that writes into a suite copies it first (``shutil.copytree``)."""
    made = {}

    def get(n: int, seed: int, **kwargs) -> str:
        key = (n, seed, tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in kwargs.items())))
        if key not in made:
            from navsim_drivedpo.synthetic.generator import generate_suite

            folder = str(tmp_path_factory.mktemp(f"suite_n{n}_seed{seed}"))
            generate_suite(folder, n, seed=seed, progress=False, **kwargs)
            made[key] = folder
        return made[key]

    return get
