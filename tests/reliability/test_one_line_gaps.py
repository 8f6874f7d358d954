"""The remaining one-line gaps (issue 23, item 5): each case is one ``drivedpo: error:`` line naming the file or
option and the reason, exit 2, never a traceback."""

from __future__ import annotations

import os

import numpy as np
import pytest

from navsim_drivedpo.cli.main import main

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2")


def _one_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.mark.parametrize("interval", ["1e-300", "0", "-0.1", "1e300", "nan"])
def test_score_interval_out_of_range_is_a_usage_error(tmp_path, capsys, interval):
    """``score --interval=1e-300`` was a ZeroDivisionError traceback."""
    scene = os.path.join(FIX, "scenes", "v2_red_light_stopline.json")
    cands = str(tmp_path / "c.npy")
    np.save(cands, np.zeros((2, 8, 3)))
    with pytest.raises(SystemExit) as e:
        main(
            [
                "score",
                "--scene",
                scene,
                "--candidates",
                cands,
                f"--interval={interval}",
                "--out",
                str(tmp_path / "o.npz"),
            ]
        )
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--interval" in err and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()
