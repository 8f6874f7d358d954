"""Shipped text names no machine and no absolute path of one (docs/architecture.md: docs are references).

Shipped = what a user reads or installs: the package (``navsim_drivedpo/``, ``hydra_plugins/``: code, docstrings and
package data), the runnable examples (``examples/``), the reference docs (``docs/*.md``; the dated reports under
``docs/reports/`` may say what they were measured on), ``README.md`` and ``agent_configs/``. None of them may
contain an absolute workplace path (``/work/...``) or speak of "this session", "this machine" or "the 2-core
machine": a reference states the behaviour, and measured figures live in a report.
"""

from __future__ import annotations

import pathlib
import re
from typing import Iterable, List

ROOT = pathlib.Path(__file__).resolve().parent.parent

# (label, compiled pattern); the phrases are matched case-insensitively, the path as written
FORBIDDEN = (
    ("absolute workplace path", re.compile(r"/work/")),
    ("'this session'", re.compile(r"\bthis session\b", re.IGNORECASE)),
    ("'the 2-core machine'", re.compile(r"\bthe 2-core machine\b", re.IGNORECASE)),
    ("'this machine'", re.compile(r"\bthis machine\b", re.IGNORECASE)),
)

PACKAGE_SUFFIXES = {".py", ".md", ".rst", ".txt", ".yaml", ".yml", ".toml", ".cfg", ".json"}


def shipped_files(root: pathlib.Path = ROOT) -> List[pathlib.Path]:
    """Every shipped text file under ``root``, sorted (missing folders are skipped)."""
    files = set()
    for package in ("navsim_drivedpo", "hydra_plugins", "examples"):
        base = root / package
        if base.is_dir():
            files.update(
                p
                for p in base.rglob("*")
                if p.is_file() and p.suffix in PACKAGE_SUFFIXES and "__pycache__" not in p.parts
            )
    docs = root / "docs"
    if docs.is_dir():
        files.update(p for p in docs.glob("*.md") if p.is_file())  # not docs/reports/
    if (root / "README.md").is_file():
        files.add(root / "README.md")
    configs = root / "agent_configs"
    if configs.is_dir():
        files.update(p for p in configs.rglob("*") if p.is_file())
    return sorted(files)


def violations(paths: Iterable[pathlib.Path], root: pathlib.Path = ROOT) -> List[str]:
    """``file:line: label: the line`` for every forbidden match in ``paths``."""
    found = []
    for path in paths:
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary package data (e.g. .npy) carries no prose
        for number, line in enumerate(text.splitlines(), 1):
            for label, pattern in FORBIDDEN:
                if pattern.search(line):
                    name = path.relative_to(root).as_posix()
                    found.append(f"{name}:{number}: {label}: {line.strip()[:160]}")
    return found


def test_shipped_text_names_no_machine_and_no_absolute_path():
    files = shipped_files()
    assert any(p.suffix == ".py" for p in files) and any(p.parent.name == "docs" for p in files)
    found = violations(files)
    assert not found, "shipped text names one machine or its paths:\n" + "\n".join(found)


def test_the_check_finds_each_forbidden_phrase(tmp_path):
    docs = tmp_path / "docs"
    (docs / "reports").mkdir(parents=True)
    (docs / "ref.md").write_text(
        "fine line\nsee /work/shared/data\nmeasured in This Session\non the 2-core machine\non this machine\n",
        encoding="utf-8",
    )
    (docs / "reports" / "2026-12-15-run.md").write_text("measured on this machine\n", encoding="utf-8")
    found = violations(shipped_files(tmp_path), tmp_path)
    assert [f.split(": ")[0] for f in found] == [f"docs/ref.md:{n}" for n in (2, 3, 4, 5)]  # reports/ not read
