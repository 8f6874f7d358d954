"""``drivedpo train``: unified distillation, then Safety DPO (docs/training.md)."""

from __future__ import annotations

from .exit_codes import OK


def set_torch_threads(n) -> None:
    """torch's and the BLAS thread pools sized to ``n`` (``--threads``), else to the cores this process may run on
    (``common.threads.use_cores``); shared with ``drivedpo ablate``. ``n`` < 1 (``--threads -4``, which torch
    refuses with a traceback) or above 4096 is a ``ValueError`` (one line, exit 2)."""
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 4096):
        raise ValueError(f"--threads: must be an int in [1, 4096], got {n!r}")
    import torch  # noqa: F401  (imported first, so that use_cores sizes its pool)

    from ..common.threads import use_cores

    use_cores(int(n) if n else None)


def _cmd_train(a) -> int:
    from dataclasses import asdict

    from ..training.run_dir import claim_run_dir
    from ..training.trainer import STAGES, TrainConfig, train

    set_torch_threads(a.threads)
    cfg = TrainConfig.load(a.config)
    if a.quiet:
        cfg.progress = False
    with claim_run_dir(cfg.out, asdict(cfg), resume=a.resume, force=a.force, resume_changed=a.resume_changed):
        out = train(cfg, [a.stage] if a.stage else list(STAGES), resume=a.resume)
    for stage, path in out.items():
        print(f"{stage}: {path}")
    return OK


def register(sub) -> None:
    t = sub.add_parser("train", help="train DriveDPO: unified distillation, then Safety DPO")
    t.add_argument("--config", required=True, help="YAML TrainConfig (see docs/training.md)")
    t.add_argument("--stage", choices=["distill", "dpo"], default=None, help="one stage only (default: both, in order)")
    t.add_argument("--resume", action="store_true", help="continue after the last complete epoch")
    t.add_argument(
        "--resume-changed",
        dest="resume_changed",
        action="store_true",
        help="with --resume: continue although the config differs from the run's (the changed fields "
        "are named when refused)",
    )
    t.add_argument(
        "--force",
        action="store_true",
        help="train afresh into a non-empty run directory (replaces the earlier run's files)",
    )
    t.add_argument("--quiet", action="store_true")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads (1 is steadier on a shared machine)")
    t.set_defaults(func=_cmd_train)
