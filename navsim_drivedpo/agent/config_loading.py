"""Instantiate the agent from the same Hydra YAML NAVSIM uses, with plain pyyaml (no Hydra needed).

``agent_from_yaml("agent_configs/drivedpo_agent_light.yaml", checkpoint_path="ckpt.pt")`` reads the
file, resolves ``${oc.env:VAR}`` / ``${oc.env:VAR,default}`` interpolations, merges the overrides
(keyword arguments; a dict value is merged into a dict node, and a dotted key such as
``**{"config.d_model": 128}`` sets a nested field), then instantiates every node with a ``_target_``
(depth first, as Hydra does; ``_convert_`` is accepted and ignored because the nodes are already
plain dicts / lists).  Other interpolations (``${...}``) raise ``ValueError``: they need Hydra.

Configs are data, not code: a ``_target_`` is built only when it is one of :data:`ALLOWED_TARGETS` (the
project's own classes).  The whole tree is checked before anything is imported or instantiated, so a
refused ``_target_`` (``os.system``, ``subprocess.run``, any other module) is never imported;
:class:`~navsim_drivedpo.common.errors.ConfigTargetError` names the file, the key path and the reason.
NAVSIM's own Hydra path (``agent=drivedpo_agent`` in NAVSIM's scripts) is NAVSIM's and does not pass here.
"""

from __future__ import annotations

import inspect
import os
import re
from typing import Any, Callable, Dict, Mapping, Optional

from ..common.config_files import read_config_file
from ..common.errors import ConfigTargetError

__all__ = [
    "load_agent_yaml",
    "instantiate",
    "agent_from_yaml",
    "locate",
    "check_targets",
    "check_arguments",
    "check_agent_config",
    "ALLOWED_TARGETS",
    "SHIPPED_AGENT_DIR",
    "shipped_agent_yaml",
]

#: The agent YAMLs shipped inside the package (wheel data): NAVSIM's Hydra config group ``agent`` of the search-path
#: plugin ``hydra_plugins/drivedpo_searchpath`` (``pkg://navsim_drivedpo.agent.configs``); ``agent_configs/`` in the
#: source checkout links here.
SHIPPED_AGENT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs", "agent")


def shipped_agent_yaml(name: str = "drivedpo_agent_light") -> str:
    """The path of a shipped agent YAML: ``drivedpo_agent`` (paper model) or ``drivedpo_agent_light``."""
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    path = os.path.join(SHIPPED_AGENT_DIR, stem + ".yaml")
    if os.sep in stem or "/" in stem or not os.path.isfile(path):
        have = sorted(f[: -len(".yaml")] for f in os.listdir(SHIPPED_AGENT_DIR) if f.endswith(".yaml"))
        raise ValueError(f"{SHIPPED_AGENT_DIR}: no shipped agent config {name!r} (shipped: {', '.join(have)})")
    return path


def _drivedpo_agent() -> Any:
    from .drivedpo_agent import DriveDPOAgent

    return DriveDPOAgent


def _constant_velocity_agent() -> Any:
    from .baselines import ConstantVelocityAgent

    return ConstantVelocityAgent


def _human_agent() -> Any:
    from .baselines import HumanAgent

    return HumanAgent


def _pdm_closed_agent() -> Any:
    from .pdm_closed_agent import PDMClosedAgent

    return PDMClosedAgent


def _trajectory_sampling() -> Any:
    from ..common.dataclasses import TrajectorySampling  # NAVSIM's / nuPlan's when installed, else ours

    return TrajectorySampling


def _model_config() -> Any:
    from ..model.config import DriveDPOModelConfig

    return DriveDPOModelConfig


#: The only ``_target_`` strings our loader builds, each mapped to a function that imports exactly that
#: class from this project (or, for nuPlan's ``TrajectorySampling``, our re-export of it).  Why an
#: allow-list: a YAML is data that people copy, download and pass to ``drivedpo evaluate --agent`` or a
#: train config; with a free ``_target_`` any such file is a program (``_target_: os.system`` runs a shell
#: command).  A target not listed here is refused by string, before any import, so naming a module in a
#: YAML can never run that module's import-time code.  Add a class here (with a test) to make it loadable.
ALLOWED_TARGETS: Dict[str, Callable[[], Any]] = {
    "navsim_drivedpo.agent.DriveDPOAgent": _drivedpo_agent,
    "navsim_drivedpo.agent.drivedpo_agent.DriveDPOAgent": _drivedpo_agent,
    "navsim_drivedpo.agent.ConstantVelocityAgent": _constant_velocity_agent,
    "navsim_drivedpo.agent.baselines.ConstantVelocityAgent": _constant_velocity_agent,
    "navsim_drivedpo.agent.HumanAgent": _human_agent,
    "navsim_drivedpo.agent.baselines.HumanAgent": _human_agent,
    "navsim_drivedpo.agent.PDMClosedAgent": _pdm_closed_agent,
    "navsim_drivedpo.agent.pdm_closed_agent.PDMClosedAgent": _pdm_closed_agent,
    "nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling": _trajectory_sampling,
    "navsim_drivedpo.common.dataclasses.TrajectorySampling": _trajectory_sampling,
    "navsim_drivedpo.model.config.DriveDPOModelConfig": _model_config,
    "navsim_drivedpo.model.DriveDPOModelConfig": _model_config,
}

_ENV = re.compile(r"\$\{oc\.env:([A-Za-z_][A-Za-z0-9_]*)(?:,([^}]*))?\}")
_ANY = re.compile(r"\$\{[^}]*\}")
_HYDRA_KEYS = ("_target_", "_convert_", "_recursive_", "_partial_")


def _env_value(m: "re.Match", where: str) -> Any:
    name, default = m.group(1), m.group(2)
    if name in os.environ:
        return os.environ[name]
    if default is None:
        raise ValueError(f"{where}: environment variable {name} is not set (used as ${{oc.env:{name}}})")
    default = default.strip().strip("'\"")
    return None if default in ("null", "None", "~") else default


def _resolve(value: Any, where: str) -> Any:
    if isinstance(value, dict):
        return {k: _resolve(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_resolve(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, str) or "${" not in value:
        return value
    full = _ENV.fullmatch(value)
    if full:  # the whole value is one ${oc.env:...}: may resolve to None
        return _env_value(full, where)
    out = _ENV.sub(lambda m: str(_env_value(m, where) or ""), value)
    left = _ANY.search(out)
    if left:
        raise ValueError(
            f"{where}: interpolation {left.group(0)!r} needs Hydra; only ${{oc.env:VAR[,default]}} is resolved here"
        )
    return out


def _set_dotted(node: Dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    for p in parts[:-1]:
        child = node.get(p)
        if not isinstance(child, dict):
            child = {}
            node[p] = child
        node = child
    node[parts[-1]] = value


def _merge(base: Dict[str, Any], overrides: Mapping[str, Any]) -> Dict[str, Any]:
    out = dict(base)
    for k, v in overrides.items():
        if "." in k:
            _set_dotted(out, k, v)
        elif isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_agent_yaml(path: str, **overrides: Any) -> Dict[str, Any]:
    """The YAML as a plain dict, interpolations resolved and overrides merged (nothing instantiated), read with the
    bounded reader (``common.config_files``: size, nesting, aliases, tags, duplicate keys); a ``_target_`` outside
    :data:`ALLOWED_TARGETS`, an ``_args_`` list and a key that is no argument of its node's class are refused here
    already (:class:`ConfigTargetError`, :func:`check_arguments`)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: agent config not found")
    node = read_config_file(path, what="agent config")
    if not isinstance(node, dict):
        raise ValueError(f"{path}: an agent config must be a mapping, got {type(node).__name__}")
    node = _resolve(node, os.path.basename(path))
    node = _merge(node, overrides)
    check_targets(node, path)
    check_arguments(node, path)
    return node


def check_agent_config(agent: str, overrides: Dict[str, Any], source: str) -> None:
    """Check (nothing built) that the agent YAML ``agent`` loads with ``overrides`` (shared by train and ablation
    configs): the overrides' own ``_target_`` nodes and keys are named in ``source`` (the user's config), a
    problem of the YAML in the YAML's file."""
    check_targets(overrides, source, "agent_overrides")
    if not isinstance(agent, str) or not os.path.exists(agent):
        raise ValueError(f"{source}: field 'agent': agent YAML not found: {agent!r}")
    try:
        node = load_agent_yaml(agent, **overrides)
        for k in ("checkpoint_path", "init_checkpoint_path"):
            v = node.get(k)
            if v is not None and (not isinstance(v, str) or not v.strip()):
                raise ConfigTargetError(
                    agent,
                    k,
                    f"{v!r} is not a checkpoint path (null = none; an empty path would start from random weights)",
                )
    except ConfigTargetError as e:
        top = e.key.split(".")[0].split("[")[0]
        if top in {str(k).split(".")[0] for k in overrides}:
            raise ConfigTargetError(source, f"agent_overrides.{e.key}", e.reason) from None
        raise ValueError(f"{source}: field 'agent': {e}") from None
    except ValueError as e:
        raise ValueError(f"{source}: field 'agent': {e}") from None


def locate(target: str) -> Any:
    """The class an allowed ``_target_`` names (:data:`ALLOWED_TARGETS`); anything else is refused unimported."""
    if target not in ALLOWED_TARGETS:
        raise ConfigTargetError(
            None, "_target_", f"_target_ {target!r} is not one of the project's classes this loader builds"
        )
    return ALLOWED_TARGETS[target]()


def _key(where: str, k: Any) -> str:
    return f"{where}.{k}" if where else str(k)


def check_targets(node: Any, source: Optional[str] = None, where: str = "") -> None:
    """Refuse (:class:`ConfigTargetError`) any ``_target_`` in the tree that is not in :data:`ALLOWED_TARGETS`,
    and any ``_partial_: true``; imports nothing. ``source`` (the file) and ``where`` (key path) go into the error."""
    if isinstance(node, list):
        for i, v in enumerate(node):
            check_targets(v, source, f"{where}[{i}]")
        return
    if not isinstance(node, dict):
        return
    if "_target_" in node:
        key = _key(where, "_target_")
        target = node["_target_"]
        if not isinstance(target, str):
            raise ConfigTargetError(source, key, f"_target_ must be a string, got {type(target).__name__}")
        if target not in ALLOWED_TARGETS:
            raise ConfigTargetError(
                source,
                key,
                f"_target_ {target!r} is not one of the project's classes this loader builds "
                "(configs are data: see ALLOWED_TARGETS in navsim_drivedpo.agent.config_loading, docs/reliability.md)",
            )
    if node.get("_partial_") not in (None, False):
        raise ConfigTargetError(source, _key(where, "_partial_"), "_partial_ is not supported (configs are data)")
    if "_args_" in node:
        raise ConfigTargetError(
            source, _key(where, "_args_"), "positional _args_ are not supported: give the arguments by name"
        )
    for k, v in node.items():
        if k not in _HYDRA_KEYS:
            check_targets(v, source, _key(where, k))


def _parameters(target: str) -> Optional[inspect.Signature]:
    try:
        return inspect.signature(ALLOWED_TARGETS[target]())
    except (TypeError, ValueError):  # no signature to check (a C class): the constructor's own error stands
        return None


def check_arguments(node: Any, source: Optional[str] = None, where: str = "") -> None:
    """Refuse (:class:`ConfigTargetError`, naming file and key path) a key of a ``_target_`` node that is not an
    argument of the class it names, and a required argument that is missing: checked against the class's
    signature before anything is built (the constructor would raise a bare ``TypeError``). Call it after
    :func:`check_targets` (it imports the allowed classes)."""
    if isinstance(node, list):
        for i, v in enumerate(node):
            check_arguments(v, source, f"{where}[{i}]")
        return
    if not isinstance(node, dict):
        return
    target = node.get("_target_")
    if isinstance(target, str) and target in ALLOWED_TARGETS:
        sig = _parameters(target)
        if sig is not None:
            params = sig.parameters
            if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
                named = [
                    n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and n != "self"
                ]
                for k in node:
                    if k not in _HYDRA_KEYS and k not in named:
                        cls = target.rsplit(".", 1)[-1]
                        raise ConfigTargetError(
                            source, _key(where, k), f"not an argument of {cls} (known: {', '.join(named)})"
                        )
            for n, p in params.items():
                if (
                    n != "self"
                    and p.default is inspect.Parameter.empty
                    and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
                    and n not in node
                ):
                    raise ConfigTargetError(
                        source, _key(where, n), f"missing: a required argument of {target.rsplit('.', 1)[-1]}"
                    )
    for k, v in node.items():
        if k not in _HYDRA_KEYS:
            check_arguments(v, source, _key(where, k))


def _build(node: Any, source: Optional[str] = None, where: str = "") -> Any:
    if isinstance(node, list):
        return [_build(v, source, f"{where}[{i}]") for i, v in enumerate(node)]
    if not isinstance(node, dict):
        return node
    kwargs = {k: _build(v, source, _key(where, k)) for k, v in node.items() if k not in _HYDRA_KEYS}
    if "_target_" not in node:
        return kwargs
    cls = ALLOWED_TARGETS[node["_target_"]]()
    try:
        return cls(**kwargs)
    except TypeError as e:  # a value of the wrong type deep in the constructor: one line naming the node
        raise ConfigTargetError(source, where or "<top level>", f"cannot build {node['_target_']}: {e}") from None


def instantiate(node: Any, source: Optional[str] = None) -> Any:
    """Hydra-style recursive instantiation of ``_target_`` nodes in plain dicts / lists, restricted to
    :data:`ALLOWED_TARGETS`: the whole tree is checked first (:func:`check_targets`), then built depth first."""
    check_targets(node, source)
    check_arguments(node, source)
    return _build(node, source)


def agent_from_yaml(path: str, **overrides: Any) -> Any:
    """Instantiate the agent described by a NAVSIM agent YAML (see the module docstring)."""
    node = load_agent_yaml(path, **overrides)
    if "_target_" not in node:
        raise ValueError(f"{path}: no top-level _target_ (expected navsim_drivedpo.agent.DriveDPOAgent)")
    return instantiate(node, source=path)
