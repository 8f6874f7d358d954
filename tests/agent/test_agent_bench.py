"""bench_agent() runs and reports every figure (tiny settings; `make bench` uses the defaults)."""

import pytest

from navsim_drivedpo.bench.agent import bench_agent


@pytest.mark.slow
def test_bench_agent_smoke(capsys):
    out = bench_agent(batch=2, reps=1, scenes=1, threads=1)
    for key in (
        "light_distill_fwd_bwd_b2_s",
        "light_dpo_fwd_bwd_b2_s",
        "light_compute_trajectory_s",
        "params_light_T40",
        "params_light_T8",
        "params_default_T40",
        "params_default_T8",
    ):
        assert out[key] > 0
    assert 0.9e6 < out["params_light_T8"] < 1.1e6 and 54e6 < out["params_default_T8"] < 56e6
    assert "compute_trajectory per scene" in capsys.readouterr().out
