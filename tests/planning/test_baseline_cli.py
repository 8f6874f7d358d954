import argparse

from navsim_drivedpo.cli.baseline import register


def test_baseline_pdm_closed_cli(synthetic_suite, capsys):
    scenes = synthetic_suite(8, seed=3)
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command"))
    a = p.parse_args(["baseline", "pdm-closed", "--scenes", scenes, "--split", "train"])
    assert a.func(a) == 0
    out = capsys.readouterr().out
    assert "PDM-Closed baseline on" in out and "mean PDMS" in out
