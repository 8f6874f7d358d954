"""The comfort filters' Savitzky-Golay matrices are built without scipy (start-up): they must be scipy's
``savgol_filter`` (mode "interp") of unit vectors, bit for bit, for every configuration NAVSIM uses and more."""

import numpy as np
import pytest

scipy_signal = pytest.importorskip("scipy.signal")

from navsim_drivedpo.scoring.comfort import filter_matrix, phase_unwrap, comfort_checks  # noqa: E402

USED = [(41, 41, 2, 0, 1.0), (41, 8, 2, 0, 1.0), (41, 41, 2, 1, 0.1), (41, 5, 3, 2, 0.1), (41, 5, 2, 1, 0.1)]
MORE = [
    (n, w, po, d, dl)
    for n in (5, 9, 20, 41, 42)
    for w in (5, 6, 8, 11, 41)
    for po in (1, 2, 3)
    for d in range(0, po + 2)
    for dl in (1.0, 0.1, 0.37)
    if po < min(w, n)
]


@pytest.mark.parametrize("cfg", USED + MORE[::7], ids=lambda c: "n%d-w%d-p%d-d%d-dl%s" % c)
def test_filter_matrix_is_scipys_bit_for_bit(cfg):
    n, w, po, d, dl = cfg
    ref = scipy_signal.savgol_filter(np.eye(n), window_length=min(w, n), polyorder=po, deriv=d, delta=dl, axis=-1)
    got = filter_matrix(n, w, po, d, dl)
    bad = np.argwhere(got != ref)
    assert len(bad) == 0, (
        f"{cfg}: {len(bad)} entries differ, e.g. {bad[0]}: {got[tuple(bad[0])]} vs {ref[tuple(bad[0])]}"
    )


def test_comfort_checks_equal_direct_scipy_filtering():
    """The six checks on random series, with the matrices vs scipy's filter applied directly (same rounding)."""
    rng = np.random.default_rng(3)
    states = np.zeros((400, 41, 11))
    states[..., 5] = rng.normal(0.0, 2.0, (400, 41)).cumsum(axis=1) * 0.1
    states[..., 6] = rng.normal(0.0, 1.0, (400, 41))
    states[..., 2] = rng.normal(0.0, 0.05, (400, 41)).cumsum(axis=1)
    got = comfort_checks(states)
    sg = scipy_signal.savgol_filter
    ax, ay = states[..., 5], states[..., 6]
    lon = np.round(sg(ax, 41, 2, axis=-1), 8)
    lat = np.round(sg(ay, 41, 2, axis=-1), 8)

    def jerk(a):
        return np.round(sg(np.round(sg(a, 8, 2, axis=-1), 8), 41, 2, deriv=1, delta=0.1, axis=-1), 8)

    h = phase_unwrap(states[..., 2])
    want = np.stack(
        [
            np.all((lon > -4.05) & (lon < 2.40), axis=-1),
            np.all(np.abs(lat) < 4.89, axis=-1),
            np.all(np.abs(jerk(np.hypot(ax, ay))) < 8.37, axis=-1),
            np.all(np.abs(jerk(ax)) < 4.13, axis=-1),
            np.all(np.abs(np.round(sg(h, 5, 3, deriv=2, delta=0.1, axis=-1), 8)) < 1.93, axis=-1),
            np.all(np.abs(np.round(sg(h, 5, 2, deriv=1, delta=0.1, axis=-1), 8)) < 0.95, axis=-1),
        ],
        axis=-1,
    )
    assert want.any() and not want.all()  # the series exercise both outcomes
    np.testing.assert_array_equal(got, want)


@pytest.mark.slow
def test_scoring_imports_no_scipy_signal():
    """``drivedpo score`` start-up: scoring (comfort included) must not import scipy.signal (seconds here)."""
    import os
    import subprocess
    import sys

    scene = os.path.join(os.path.dirname(__file__), "..", "fixtures", "scenes_json", "straight_3lane_lead.json")
    code = (
        "import sys, numpy as np\n"
        "from navsim_drivedpo.scenes.scene_json import load_scene_json\n"
        "from navsim_drivedpo.scoring import score_candidates\n"
        f"r = score_candidates(load_scene_json({scene!r}), np.zeros((3, 8, 3)), 0.5)\n"
        "assert r.c.shape == (3,)\n"
        "print(sorted(m for m in sys.modules if m.startswith('scipy.signal')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
