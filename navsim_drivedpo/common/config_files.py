"""The one bounded reader of every YAML and JSON file the project reads (agent YAMLs, train and ablation configs,
two-stage mappings, scene JSON with its lane graph).

A config file is data that people download, so reading one must not be a way to run code, exhaust memory or hang:

* only a regular file is read (``common.bounded_io.read_regular_file``: a non-blocking open, ``fstat``; a FIFO or
  a device is refused at once), and only up to a size (``max_bytes``);
* YAML is read event by event from PyYAML's C parser (``yaml.CParser`` via ``CSafeLoader``, the pure-Python parser
  when libyaml is missing) and the Python objects are built here, without recursion, so that before anything is
  built: the nesting depth is bounded (``max_depth``; never a ``RecursionError``), every node counts against
  ``max_nodes`` and an alias counts as the whole subtree it repeats (the "billion laughs" file of nine levels of
  nine aliases is refused at its first alias beyond the bound, after a few hundred events), an explicit tag other
  than YAML's plain types (``!!python/object``, ``!!binary``, ``!custom``) is refused, a duplicated mapping key is
  refused (YAML would keep the last value), and a key must be a scalar;
* JSON is checked for its nesting depth before parsing (brackets inside strings do not count), then parsed with
  duplicate keys refused;
* every failure is one :class:`~navsim_drivedpo.common.errors.ConfigFileError` (a ``ValueError``) naming the file,
  the key path (``reactive_all_mapping[3][2]``, ``config.d_model``) and the reason, or whatever ``error(key,
  reason)`` the caller passes (the scene JSON importer raises ``SceneFormatError``).

Plain scalars resolve as ``yaml.safe_load`` resolves them (YAML 1.1: ``yes`` is True, ``1e3`` is a string,
``1.0e3`` a float); merge keys (``<<: *base``) work as in ``safe_load``.
"""

from __future__ import annotations

import json
import os
import re
from typing import Any, Callable, Dict, List, Optional

from .bounded_io import read_regular_file
from .errors import ConfigFileError

__all__ = [
    "read_config_file",
    "parse_yaml_text",
    "parse_json_text",
    "check_json_depth",
    "CONFIG_MAX_BYTES",
    "CONFIG_MAX_NODES",
    "CONFIG_MAX_DEPTH",
    "yaml_loader_is_c",
]

#: an agent YAML, a train or ablation config: the shipped ones are under 4 KiB; 1 MiB leaves room for any
#: hand-written config and keeps a downloaded file from costing more than milliseconds to read
CONFIG_MAX_BYTES = 1 << 20
#: nodes (scalars, mappings, sequences; an alias counts as the nodes it repeats) of such a config: the shipped
#: ones have under 200
CONFIG_MAX_NODES = 100_000
#: nesting depth of such a config: the shipped ones need 3
CONFIG_MAX_DEPTH = 32

ErrorFactory = Callable[[str, str], Exception]

_TAG = "tag:yaml.org,2002:"
#: the explicit tags a file may carry: YAML's plain types (what ``safe_load`` builds anyway)
_SAFE_SCALAR_TAGS = frozenset(_TAG + t for t in ("str", "int", "float", "bool", "null", "timestamp"))
_MAP_TAG = _TAG + "map"
_SEQ_TAG = _TAG + "seq"
_MERGE_TAG = _TAG + "merge"
_STR_TAG = _TAG + "str"


class _Merge:
    """The ``<<`` key of a mapping (YAML merge key)."""


_MERGE = _Merge()
_NO_KEY = object()


def yaml_loader_is_c() -> bool:
    """True when PyYAML's C parser (libyaml) is used."""
    import yaml

    return hasattr(yaml, "CSafeLoader")


def _tag_name(tag: str) -> str:
    return "!!" + tag[len(_TAG) :] if tag.startswith(_TAG) else tag


def _join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


class _Frame:
    """A mapping or sequence being built; its key path is computed only for a message (``path``)."""

    __slots__ = ("obj", "is_map", "parent", "slot", "key", "anchor", "start", "merges", "line")

    def __init__(self, obj, parent, slot, anchor, start, line):
        self.obj = obj
        self.is_map = isinstance(obj, dict)
        self.parent = parent
        self.slot = slot  # the key or index of this node in its parent
        self.key = _NO_KEY
        self.anchor = anchor
        self.start = start
        self.merges: Optional[List[dict]] = None
        self.line = line

    @property
    def path(self) -> str:
        if self.parent is None:
            return ""
        return _slot_path(self.parent, self.slot)


def _slot_path(parent: "_Frame", slot: Any) -> str:
    if not parent.is_map:
        return f"{parent.path}[{slot}]"
    return _join(parent.path, "<<" if slot is _MERGE else slot)


class _YamlBuilder:
    """Plain Python objects built from PyYAML parser events, within the node and depth bounds; every failure is
    ``error(key_path, reason)``. One instance per document: :func:`parse_yaml_text` feeds it the events."""

    def __init__(self, yaml, error: ErrorFactory, max_nodes: int, max_depth: int):
        self.yaml = yaml
        self.error = error
        self.max_nodes = max_nodes
        self.max_depth = max_depth
        self.resolver = yaml.resolver.Resolver()
        # first character -> resolvers ("" for the empty scalar)
        self.implicit_first = self.resolver.yaml_implicit_resolvers
        # (a resolver for any first character: every plain scalar is resolved)
        self.shortcut = None not in self.implicit_first
        self.constructor = yaml.constructor.SafeConstructor()
        self.scalar_constructors = yaml.constructor.SafeConstructor.yaml_constructors
        self.stack: List[_Frame] = []
        self.anchors: Dict[str, tuple] = {}  # anchor -> (object, expanded node count)
        self.nodes = 0
        self.documents = 0
        self.root: Any = None

    def child_path(self) -> str:  # the key path of the node the next event builds (only for messages)
        stack = self.stack
        if not stack:
            return "<document>"
        top = stack[-1]
        if not top.is_map:
            return _slot_path(top, len(top.obj))
        return top.path if top.key is _NO_KEY else _slot_path(top, top.key)

    def scalar(self, e) -> Any:
        yaml = self.yaml
        tag = e.tag
        if tag is None or tag == "!":
            value = e.value
            if not e.implicit[0] or (self.shortcut and value and value[0] not in self.implicit_first):
                return value  # quoted, or a plain scalar no implicit type starts with: a string
            tag = self.resolver.resolve(yaml.ScalarNode, value, e.implicit)
        elif tag not in _SAFE_SCALAR_TAGS:
            raise self.error(
                self.child_path(),
                f"line {e.start_mark.line + 1}: tag {_tag_name(e.tag)!r} is not read (config files are data)",
            )
        if tag == _STR_TAG:
            return e.value
        if tag == _MERGE_TAG:
            return _MERGE
        try:
            return self.scalar_constructors[tag](self.constructor, yaml.ScalarNode(tag, e.value, style=e.style))
        # (a bad value of an explicit tag: PyYAML's constructors raise KeyError for !!bool maybe, AttributeError
        # for !!timestamp x, IndexError for an empty !!int)
        except (yaml.YAMLError, ValueError, TypeError, OverflowError, KeyError, AttributeError, IndexError) as x:
            raise self.error(
                self.child_path(), f"line {e.start_mark.line + 1}: bad {tag[len(_TAG) :]} {e.value!r} ({x})"
            ) from None

    def attach(self, value: Any, line: int) -> None:
        if not self.stack:
            self.root = value
            return
        top = self.stack[-1]
        if not top.is_map:
            top.obj.append(value)
            return
        error = self.error
        if top.key is _NO_KEY:  # value is a key
            if value is _MERGE:
                top.key = _MERGE
                return
            if isinstance(value, (dict, list)):
                raise error(_join(top.path, "<key>"), f"line {line}: a mapping key must be a scalar")
            if value in top.obj:
                raise error(_join(top.path, value), f"line {line}: duplicate key {value!r} (YAML would keep the last)")
            top.key = value
            return
        if top.key is _MERGE:
            merged = value if isinstance(value, list) else [value]
            if not all(isinstance(m, dict) for m in merged):
                raise error(_join(top.path, "<<"), f"line {line}: a merge key needs a mapping or a list of mappings")
            top.merges = (top.merges or []) + merged
        else:
            top.obj[top.key] = value
        top.key = _NO_KEY

    def count(self, n: int, line: int) -> None:
        """``n`` more nodes (an alias: the nodes it repeats), refused beyond ``max_nodes``."""
        self.nodes += n
        if self.nodes > self.max_nodes:
            raise self.error(
                self.child_path(),
                f"line {line}: more than {self.max_nodes} nodes (aliases count as the nodes they repeat)",
            )

    def on_scalar(self, e) -> None:
        self.count(1, e.start_mark.line + 1)
        value = self.scalar(e)
        if e.anchor is not None:
            self.anchors[e.anchor] = (value, 1)
        self.attach(value, e.start_mark.line + 1)

    def on_collection_start(self, e, is_map: bool) -> None:
        line = e.start_mark.line + 1
        stack = self.stack
        if e.tag is not None and e.tag != "!" and e.tag != (_MAP_TAG if is_map else _SEQ_TAG):
            raise self.error(
                self.child_path(), f"line {line}: tag {_tag_name(e.tag)!r} is not read (config files are data)"
            )
        parent = stack[-1] if stack else None
        if parent is not None and parent.is_map and parent.key is _NO_KEY:
            raise self.error(_join(parent.path, "<key>"), f"line {line}: a mapping key must be a scalar")
        if len(stack) >= self.max_depth:
            raise self.error(self.child_path(), f"line {line}: nested more than {self.max_depth} levels deep")
        self.count(1, line)
        slot = None if parent is None else (parent.key if parent.is_map else len(parent.obj))
        stack.append(_Frame({} if is_map else [], parent, slot, e.anchor, self.nodes, line))

    def on_collection_end(self) -> None:
        f = self.stack.pop()
        obj = f.obj
        if f.merges:
            merged: Dict[Any, Any] = {}
            for m in reversed(f.merges):  # earlier mappings of a merge list win
                merged.update(m)
            merged.update(obj)
            obj = merged
        if f.anchor is not None:
            self.anchors[f.anchor] = (obj, self.nodes - f.start + 1)
        self.attach(obj, f.line)

    def on_alias(self, e) -> None:
        line = e.start_mark.line + 1
        if e.anchor not in self.anchors:
            raise self.error(self.child_path(), f"line {line}: alias *{e.anchor} of an unknown or open anchor")
        value, size = self.anchors[e.anchor]
        self.count(size, line)
        self.attach(value, line)

    def on_document_start(self, e) -> None:
        self.documents += 1
        if self.documents > 1:
            raise self.error("<document>", f"line {e.start_mark.line + 1}: more than one YAML document")


def parse_yaml_text(
    text: str, error: ErrorFactory, max_nodes: int = CONFIG_MAX_NODES, max_depth: int = CONFIG_MAX_DEPTH
) -> Any:
    """The one document of YAML ``text`` as plain Python objects (dict / list / scalars), built from the parser's
    events with the bounds of the module docstring; ``error(key_path, reason)`` raised on any failure."""
    import yaml
    from yaml import events as ev

    loader_cls = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    builder = _YamlBuilder(yaml, error, max_nodes, max_depth)
    MappingStart, SequenceStart, ScalarEv, AliasEv = (
        ev.MappingStartEvent,
        ev.SequenceStartEvent,
        ev.ScalarEvent,
        ev.AliasEvent,
    )
    CollectionEnd, DocumentStart = (ev.MappingEndEvent, ev.SequenceEndEvent), ev.DocumentStartEvent
    loader = loader_cls(text)
    try:
        while loader.check_event():
            e = loader.get_event()
            cls = type(e)
            if cls is ScalarEv:
                builder.on_scalar(e)
            elif cls is MappingStart or cls is SequenceStart:
                builder.on_collection_start(e, cls is MappingStart)
            elif cls in CollectionEnd:
                builder.on_collection_end()
            elif cls is AliasEv:
                builder.on_alias(e)
            elif cls is DocumentStart:
                builder.on_document_start(e)
    except yaml.YAMLError as x:
        mark = getattr(x, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(x, "problem", None) or str(x).splitlines()[0]
        raise error("<document>", f"not valid YAML ({where}{problem})") from None
    finally:
        loader.dispose()
    return builder.root


def check_json_depth(text: str, max_depth: int, error: ErrorFactory) -> None:
    """Refuse JSON ``text`` nested deeper than ``max_depth`` before parsing it (brackets inside strings do not
    count): ``json.loads`` recurses and would raise ``RecursionError``."""
    import numpy as np

    stripped = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text)
    b = np.frombuffer(stripped.encode("utf-8", "surrogatepass"), dtype=np.uint8)
    step = np.isin(b, (ord("["), ord("{"))).astype(np.int32) - np.isin(b, (ord("]"), ord("}"))).astype(np.int32)
    if len(step) and int(np.cumsum(step).max()) > max_depth:
        raise error("<document>", f"nested more than {max_depth} levels deep")


def parse_json_text(text: str, error: ErrorFactory, max_depth: int = CONFIG_MAX_DEPTH) -> Any:
    """JSON ``text`` parsed after :func:`check_json_depth`, a duplicated key refused; ``error(key, reason)``."""
    check_json_depth(text, max_depth, error)

    def pairs(items):
        out: Dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise error(k, f"duplicate key {k!r} (JSON would keep the last)")
            out[k] = v
        return out

    try:
        return json.loads(text, object_pairs_hook=pairs)
    except json.JSONDecodeError as e:
        raise error("<document>", f"not valid JSON (line {e.lineno}: {e.msg}; truncated?)") from None
    except RecursionError:  # check_json_depth bounds it; kept for safety
        raise error("<document>", "nested too deeply") from None


def read_config_file(
    path: str,
    *,
    what: str = "config file",
    fmt: Optional[str] = None,
    max_bytes: int = CONFIG_MAX_BYTES,
    max_nodes: int = CONFIG_MAX_NODES,
    max_depth: int = CONFIG_MAX_DEPTH,
    error: Optional[ErrorFactory] = None,
) -> Any:
    """The parsed content of the YAML or JSON file ``path`` (``fmt`` ``"yaml"`` / ``"json"``; by default from the
    extension: ``.json`` is JSON, anything else YAML), read within the bounds of the module docstring.

    ``what`` names the file's role in the messages ("agent config", "two-stage mapping"); ``error(key, reason)``
    builds the exception (default :class:`ConfigFileError` naming ``path``)."""
    fail: ErrorFactory = error or (lambda key, reason: ConfigFileError(path, key, reason))
    if fmt is None:
        fmt = "json" if path.lower().endswith(".json") else "yaml"
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: {what} not found")
    raw = read_regular_file(path, max_bytes, lambda reason: fail("<file>", f"{what}: {reason}"))
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise fail("<file>", f"{what}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    if fmt == "json":
        return parse_json_text(text, fail, max_depth)
    return parse_yaml_text(text, fail, max_nodes, max_depth)
