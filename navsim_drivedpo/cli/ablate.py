"""``drivedpo ablate --preset NAME --out DIR``: the ablation protocol of the paper's Tables 3 and 4.

See docs/ablation.md.
"""

from __future__ import annotations

from .exit_codes import OK
from .train import set_torch_threads


def _cmd_ablate(a) -> int:
    from ..experiments.ablation import run_ablation
    from ..experiments.ablation_config import load_config

    set_torch_threads(a.threads)
    variants = [v for v in a.variants.split(",") if v] if a.variants else None
    cfg = load_config(a.preset, a.config, seeds=a.seeds, workers=a.workers, variants=variants)
    if cfg.protocol == "converged":
        from ..experiments.converged import run_converged

        run_converged(cfg, a.out)
    else:
        run_ablation(cfg, a.out)
    return OK


def register(sub) -> None:
    from ..experiments.ablation_config import PRESETS

    b = sub.add_parser(
        "ablate", help="paper Table 3 / Table 4 ablation protocol (preset, resumable per run; docs/ablation.md)"
    )
    b.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="proving-ground",
        help="named configuration (docs/ablation.md); tiny = the whole protocol in < 1 min; dpo-converged = Safety "
        "DPO after converged distillation (tiny-converged: the same on the tiny suite)",
    )
    b.add_argument("--config", default=None, help="YAML mapping of AblationConfig fields applied over the preset")
    b.add_argument("--out", required=True, help="output folder (rerun with the same folder to resume)")
    b.add_argument("--seeds", type=int, default=None, help="override the preset's number of seeds")
    b.add_argument("--workers", type=int, default=None, help="parallel processes (1 torch thread each)")
    b.add_argument(
        "--variants",
        default=None,
        help="comma-separated variants (default: the paper's tables and the control; 'all' adds the "
        "supplementary unified_xyth and dpo_mode)",
    )
    b.add_argument("--threads", type=int, default=None, help="torch CPU threads of the main process")
    b.set_defaults(func=_cmd_ablate)
