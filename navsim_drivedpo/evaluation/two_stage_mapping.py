"""The two-stage (navhard) mapping file: which original frames pair up, and their second-stage frames.

NAVSIM v2.2 keeps it in the split config as ``reactive_all_mapping`` (e.g.
``train_test_split/navhard_two_stage.yaml``), a list of triples::

    reactive_all_mapping:
    - - <now_token>                 # original frame
      - <previous_token>            # the original frame 0.5 s earlier in the same log
      - - [<now2_token>, <previous2_token>]   # second-stage (synthetic) pairs, 0.5 s apart
        - [...]

:func:`read_mapping` reads that key from a YAML file (NAVSIM's split config itself works) or from a JSON file
of the same shape, and returns NAVSIM's in-memory form ``{(now, previous): [(now2, previous2), ...]}``
(:data:`navsim_drivedpo.evaluation.two_stage.Mapping`). As in NAVSIM's ``main``, a later triple with the same
(now, previous) replaces an earlier one. Every malformed entry is a :class:`MappingFormatError` naming the file,
the field (``reactive_all_mapping[i][2][j]``) and the reason.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Dict, Iterable, List, Optional, Sequence, Set, Tuple, Union

from ..common.errors import SceneFormatError

MAPPING_KEY = "reactive_all_mapping"
Mapping = Dict[Tuple[str, str], List[Tuple[str, str]]]


class MappingFormatError(SceneFormatError):
    """A two-stage mapping file is malformed (file, field, reason in one line)."""


def _token(path: str, field: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise MappingFormatError(path, field, f"expected a token (string), got {type(value).__name__}")
    tok = str(value)
    if not tok:
        raise MappingFormatError(path, field, "empty token")
    return tok


def parse_mapping(raw: Any, path: str = "<mapping>") -> Mapping:
    """NAVSIM's ``all_mappings`` of a parsed ``reactive_all_mapping`` list (see the module docstring)."""
    if not isinstance(raw, list):
        got = type(raw).__name__
        raise MappingFormatError(path, MAPPING_KEY, f"expected a list of [now, previous, pairs], got {got}")
    out: Mapping = {}
    for i, item in enumerate(raw):
        field = f"{MAPPING_KEY}[{i}]"
        if not isinstance(item, (list, tuple)) or len(item) != 3:
            raise MappingFormatError(path, field, "expected [now_token, previous_token, [[now2, previous2], ...]]")
        now = _token(path, field + "[0]", item[0])
        prev = _token(path, field + "[1]", item[1])
        if now == prev:
            raise MappingFormatError(path, field, f"now and previous are the same token {now!r}")
        pairs = item[2]
        if not isinstance(pairs, (list, tuple)):
            raise MappingFormatError(path, field + "[2]", f"expected a list of pairs, got {type(pairs).__name__}")
        second: List[Tuple[str, str]] = []
        for j, pair in enumerate(pairs):
            pf = f"{field}[2][{j}]"
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise MappingFormatError(path, pf, "expected [now2_token, previous2_token]")
            second.append((_token(path, pf + "[0]", pair[0]), _token(path, pf + "[1]", pair[1])))
        if not second:
            raise MappingFormatError(path, field + "[2]", "no second-stage pairs (the stage-two mean would be NaN)")
        out[(now, prev)] = second
    if not out:
        raise MappingFormatError(path, MAPPING_KEY, "empty: no (now, previous) pair")
    return out


#: bounds of a mapping file (``common.config_files``): NAVSIM's navhard split config is a few MB; 64 MiB and 8
#: million nodes leave ten times that room while keeping a hostile file from costing more than seconds and ~1 GiB
MAX_MAPPING_BYTES = 64 << 20
MAX_MAPPING_NODES = 8_000_000
#: the format needs 5 levels (document, list, triple, pairs, pair)
MAX_MAPPING_DEPTH = 16


def read_mapping(path: str) -> Mapping:
    """The mapping of a YAML (``*.yaml`` / ``*.yml``: NAVSIM's split config) or JSON file with a top-level
    ``reactive_all_mapping`` list, read with the bounded reader (``common.config_files``: regular file, size,
    nesting, aliases, tags and duplicate keys refused, the C YAML parser when installed)."""
    from ..common.config_files import read_config_file

    if not os.path.exists(path):
        raise FileNotFoundError(f"--two-stage: {path} not found")
    doc = read_config_file(
        path,
        what="two-stage mapping",
        fmt="yaml" if path.lower().endswith((".yaml", ".yml")) else "json",
        max_bytes=MAX_MAPPING_BYTES,
        max_nodes=MAX_MAPPING_NODES,
        max_depth=MAX_MAPPING_DEPTH,
        error=lambda key, reason: MappingFormatError(path, key, reason),
    )
    if not isinstance(doc, dict) or MAPPING_KEY not in doc:
        raise MappingFormatError(path, MAPPING_KEY, "missing (expected a top-level key, as in NAVSIM's split configs)")
    return parse_mapping(doc[MAPPING_KEY], path)


def mapping_to_yaml_list(mapping: Mapping) -> List[Any]:
    """The ``reactive_all_mapping`` list of a mapping (for writing a split config)."""
    return [[now, prev, [[a, b] for a, b in pairs]] for (now, prev), pairs in mapping.items()]


def restrict_mapping(mapping: Mapping, original_tokens: Optional[Iterable[str]]) -> Mapping:
    """NAVSIM ``main``: keep the pairs whose now OR previous token is among ``original_tokens`` (all when None)."""
    if original_tokens is None:
        return dict(mapping)
    keep: Set[str] = set(original_tokens)
    return {k: v for k, v in mapping.items() if k[0] in keep or k[1] in keep}


def stage_of_tokens(mapping: Mapping) -> Dict[str, str]:
    """``{token: "original" | "synthetic"}`` by the token's place in the mapping (stage one: now / previous;
    stage two: the pairs). A token in both places is an error (NAVSIM would score it once, in one stage)."""
    stage: Dict[str, str] = {}
    for (now, prev), pairs in mapping.items():
        stage[now] = stage[prev] = "original"
    for (now, prev), pairs in mapping.items():
        for a, b in pairs:
            for t in (a, b):
                if stage.get(t) == "original":
                    raise ValueError(f"token {t!r} is both a stage-one and a stage-two frame of the mapping")
                stage[t] = "synthetic"
    return stage


class SplitMapping(dict):
    """The mapping of a split (``{(now, previous): pairs}``) with ``left_out``: the mapping file's (now, previous)
    pairs that have no frame in the split and were left out (empty without a split)."""

    left_out: List[Tuple[str, str]]

    def __init__(self, *args: Any, left_out: Sequence[Tuple[str, str]] = (), **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.left_out = list(left_out)


#: how many left-out pairs a message names
LEFT_OUT_LISTED = 5


def describe_left_out(left_out: Sequence[Tuple[str, str]], mapping_path: str, split: Optional[str]) -> str:
    """``"<n> pair(s) of <file> have no frame in split '<split>' and are left out (now tokens: a, b, ...)"``."""
    names = ", ".join(now for now, _ in left_out[:LEFT_OUT_LISTED]) + (
        " ..." if len(left_out) > LEFT_OUT_LISTED else ""
    )
    return (
        f"{len(left_out)} pair(s) of {mapping_path} have no frame in split '{split}' and are left out of both "
        f"stages (now tokens: {names})"
    )


def resolve_frames(
    scenes: Union[str, Sequence[str]], mapping_path: str, split: Optional[str] = None, strict: bool = False
) -> Tuple[SplitMapping, Dict[str, str], Dict[str, Any]]:
    """(mapping, ``{token: "original" | "synthetic"}``, ``{token: SceneEntry}``) of a two-stage split: the pairs
    of ``mapping_path`` with a now or previous frame in ``split`` of ``scenes`` (all pairs when None; NAVSIM
    keeps those in its scene filter), every frame of them looked up in ``scenes`` including a two-stage suite's
    extra frames. ValueError when no pair is left or a frame has no scene file (before anything runs).

    Pairs the split leaves out are never dropped silently: they are named (count and first now tokens) in one
    ``warning:`` line on stderr and kept in ``mapping.left_out`` (the evaluation's summary names them too);
    with ``strict`` they are a ``ValueError``."""
    from .common import select_scenes

    full = read_mapping(mapping_path)
    mapping = SplitMapping(full)
    if split is not None:
        kept = restrict_mapping(full, [e.token for e in select_scenes(scenes, split)])
        mapping = SplitMapping(kept, left_out=[k for k in full if k not in kept])
    if not mapping:
        raise ValueError(f"--two-stage: no pair of {mapping_path} has a frame in split '{split}' of {scenes}")
    if mapping.left_out:
        msg = describe_left_out(mapping.left_out, mapping_path, split)
        if strict:
            raise ValueError(f"--two-stage (--strict): {msg}")
        print(f"warning: --two-stage: {msg} (--strict makes this an error)", file=sys.stderr)
    stage = stage_of_tokens(mapping)
    index: Dict[str, Any] = {}
    for e in select_scenes(scenes, include_two_stage=True):
        if e.token in index:
            raise ValueError(f"--scenes: token {e.token} has two scene files: {index[e.token].path} and {e.path}")
        index[e.token] = e
    missing = [t for t in stage if t not in index]
    if missing:
        raise ValueError(
            f"--two-stage: {len(missing)} token(s) of {mapping_path} have no scene file in {scenes}: "
            + ", ".join(missing[:5])
            + (" ..." if len(missing) > 5 else "")
        )
    return mapping, stage, index
