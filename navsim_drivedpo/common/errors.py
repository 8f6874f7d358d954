"""Error types. Every input error names the file (when there is one), the field and the reason."""

from __future__ import annotations

from typing import Optional


class SceneFormatError(ValueError):
    """A scene (or cache) file is malformed: raised with file, field and reason in one line."""

    def __init__(self, path: Optional[str], field: str, reason: str):
        self.path = path
        self.field = field
        self.reason = reason
        where = f"{path}: " if path else ""
        super().__init__(f"{where}field '{field}': {reason}")


class VocabularyMismatchError(ValueError):
    """Two things that must share one anchor vocabulary do not (a score cache built for another vocabulary, a
    checkpoint trained with another one): names both vocabulary hashes (``anchors.vocabulary.vocabulary_hash``)
    and where each came from."""

    def __init__(self, expected_hash: str, expected_source: str, actual_hash: str, actual_source: str, what: str = ""):
        self.expected_hash = expected_hash
        self.expected_source = expected_source
        self.actual_hash = actual_hash
        self.actual_source = actual_source
        lead = f"{what}: " if what else "anchor vocabulary mismatch: "
        super().__init__(
            f"{lead}{actual_source} has vocabulary hash {actual_hash or '<none>'}, "
            f"{expected_source} has {expected_hash or '<none>'}"
        )


class ConfigTargetError(ValueError):
    """A config YAML names a ``_target_`` we do not build (configs are data, not code): raised with the file,
    the key path of the node and the reason, before anything in the file is imported or instantiated."""

    def __init__(self, path: Optional[str], key: str, reason: str):
        self.path = path
        self.key = key
        self.reason = reason
        where = f"{path}: " if path else ""
        super().__init__(f"{where}key '{key}': {reason}")


class OutputRefusedError(ValueError):
    """An output path that would destroy an input or an earlier result (``--out`` naming an input, an existing
    file without ``--force``, a run directory in use): raised with the path and the reason in one line."""

    def __init__(self, path: str, reason: str):
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class ConfigFileError(ValueError):
    """A YAML or JSON file the project reads (agent YAML, train / ablation config, two-stage mapping) is
    malformed or outside the reader's bounds (``common.config_files``): raised with the file, the key path and
    the reason in one line, before anything in the file is used."""

    def __init__(self, path: Optional[str], key: str, reason: str):
        self.path = path
        self.key = key
        self.reason = reason
        where = f"{path}: " if path else ""
        what = "" if key in ("", "<file>", "<document>") else f"key '{key}': "
        super().__init__(f"{where}{what}{reason}")
