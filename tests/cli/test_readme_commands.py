"""The README command table and the parser list the same commands and subcommands (both ways)."""

from __future__ import annotations

import argparse
import importlib
import os
import re

from navsim_drivedpo.cli.main import GROUPS, build_parser

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
#: a path built into the source checkout (its test, tool or fixture folders), an absolute path, or __file__
CHECKOUT_PATH = r"""os\.path\.join\([^)]*["'](tests|tools|dev|fixtures)["']|["']/work/|__file__"""


def _choices(parser: argparse.ArgumentParser) -> dict:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def parser_commands() -> set:
    out = set()
    for name, p in _choices(build_parser()).items():
        subs = _choices(p)
        out |= {f"{name} {s}" for s in subs} if subs else {name}
    return out


def readme_commands() -> set:
    with open(os.path.join(ROOT, "README.md")) as fh:
        text = fh.read()
    section = text.split("## Command line", 1)[1].split("\n## ", 1)[0]
    out = set()
    groups = {c.split()[0] for c in parser_commands() if " " in c}
    for m in re.finditer(r"^\| `drivedpo ([^`]*)`", section, re.M):
        words = m.group(1).split()
        out.add(" ".join(words[:2]) if words[0] in groups else words[0])
    return out


def test_readme_table_matches_the_parser():
    parser, readme = parser_commands(), readme_commands()
    assert not parser - readme, f"commands missing from the README table: {sorted(parser - readme)}"
    assert not readme - parser, f"README table rows for commands the parser does not have: {sorted(readme - parser)}"


def test_one_module_per_command_named_after_it():
    choices = _choices(build_parser())
    assert list(choices) == list(GROUPS)
    for name in GROUPS:
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(f"navsim_drivedpo.cli.{name}").register(sub)
        assert list(sub.choices) == [name], f"cli/{name}.py registers {list(sub.choices)}"


def test_command_modules_do_not_call_back_into_main():
    cli = os.path.join(ROOT, "navsim_drivedpo", "cli")
    for name in GROUPS:
        with open(os.path.join(cli, name + ".py")) as fh:
            src = fh.read()
        assert not re.search(
            r"from \.main import|from \. import main|"
            r"navsim_drivedpo\.cli\.main import|import navsim_drivedpo\.cli\.main",
            src,
        ), f"cli/{name}.py imports cli.main"


def test_cli_and_bench_build_no_paths_into_the_checkout():
    pkg = os.path.join(ROOT, "navsim_drivedpo")
    bad = []
    for sub in ("cli", "bench"):
        for f in sorted(os.listdir(os.path.join(pkg, sub))):
            if not f.endswith(".py"):
                continue
            with open(os.path.join(pkg, sub, f)) as fh:
                for i, line in enumerate(fh, 1):
                    code = line.split("#")[0]
                    if re.search(CHECKOUT_PATH, code):
                        bad.append(f"{sub}/{f}:{i}: {line.strip()}")
    assert not bad, "paths into the checkout:\n" + "\n".join(bad)
