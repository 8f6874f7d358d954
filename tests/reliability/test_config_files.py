"""One bounded reader for every YAML and JSON file (issue 23, item 1): ``common.config_files``.

Every reader of the project (agent YAMLs, train and ablation configs, two-stage mappings, scene JSON) goes through
it: regular files only, a size bound, nesting bounded before anything recurses, aliases counted as the nodes they
repeat, tags and duplicate keys refused; every failure one ``ValueError`` line naming the file and the key path.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
import yaml

from navsim_drivedpo.agent.config_loading import agent_from_yaml, load_agent_yaml, shipped_agent_yaml
from navsim_drivedpo.cli.main import main
from navsim_drivedpo.common.config_files import parse_yaml_text, read_config_file
from navsim_drivedpo.common.errors import ConfigFileError, ConfigTargetError
from navsim_drivedpo.evaluation.two_stage_mapping import read_mapping
from navsim_drivedpo.experiments.ablation_config import load_config
from navsim_drivedpo.training.trainer import TrainConfig

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")


def billion_laughs(target: bool = True) -> str:
    """Nine levels of nine aliases: 9**9 = 387 million leaves once expanded, 10 lines of text."""
    lines = ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    prev = "a"
    for i in range(8):
        n = chr(ord("b") + i)
        lines.append(f"{n}: &{n} [" + ", ".join([f"*{prev}"] * 9) + "]")
        prev = n
    if target:
        lines.append("_target_: navsim_drivedpo.agent.DriveDPOAgent")
    lines.append(f"config: *{prev}")
    return "\n".join(lines) + "\n"


def _err(path):
    return lambda key, reason: ConfigFileError(path, key, reason)


def _one_line(e: BaseException, *needles: str) -> None:
    msg = str(e)
    assert "\n" not in msg, msg
    for n in needles:
        assert n in msg, (n, msg)


# ------------------------------------------------------------------------------------------- every reader
def _write(tmp_path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _train_yaml(extra: str) -> str:
    return "scenes: s\npdms_cache: c\nout: o\n" + extra


#: reader name -> (file name, valid prefix, call)
READERS = {
    "agent": ("agent.yaml", "_target_: navsim_drivedpo.agent.DriveDPOAgent\n", lambda p: load_agent_yaml(p)),
    "train": ("train.yaml", _train_yaml(""), lambda p: TrainConfig.load(p)),
    "ablate": ("ablate.yaml", "seeds: 1\n", lambda p: load_config("tiny", p)),
    "mapping_yaml": ("mapping.yaml", "", lambda p: read_mapping(p)),
}

DEEP_BLOCK = "".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "v: 1\n"
CASES = {
    "deep_flow": ("x: " + "[" * 50_000 + "]" * 50_000 + "\n", "nest"),
    "deep_block": (DEEP_BLOCK, "nested more than"),
    "python_tag": ("x: !!python/object/apply:os.system ['touch MARKER']\n", "!!python/object/apply:os.system"),
    "duplicate_key": ("x: 1\nx: 2\n", "duplicate key 'x'"),
    "billion_laughs": (billion_laughs(target=False).replace("config:", "x:"), "aliases count"),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("reader", sorted(READERS))
def test_every_reader_refuses_hostile_yaml_in_one_line(tmp_path, reader, case):
    name, prefix, call = READERS[reader]
    body, needle = CASES[case]
    marker = tmp_path / "MARKER"
    path = _write(tmp_path, name, prefix + body.replace("MARKER", str(marker)))
    with pytest.raises(ValueError) as e:
        call(path)
    _one_line(e.value, path, needle)
    assert not marker.exists()


@pytest.mark.parametrize("reader", sorted(READERS))
def test_every_reader_refuses_a_fifo_and_dev_zero_without_blocking(tmp_path, reader):
    name, _, call = READERS[reader]
    fifo = str(tmp_path / name)
    os.mkfifo(fifo)
    with pytest.raises(ValueError) as e:
        call(fifo)
    _one_line(e.value, fifo, "not a regular file")
    if reader != "mapping_yaml":  # (the mapping reader picks JSON or YAML by the name)
        with pytest.raises(ValueError, match="not a regular file"):
            call("/dev/zero")


def test_oversized_config_is_refused_by_its_size(tmp_path):
    path = _write(tmp_path, "big.yaml", "# " + "x" * (2 << 20) + "\n")
    with pytest.raises(ValueError) as e:
        load_agent_yaml(path)
    _one_line(e.value, path, "bytes, more than")


def test_json_mappings_deep_and_duplicated_are_refused(tmp_path):
    deep = _write(tmp_path, "deep.json", '{"reactive_all_mapping": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(ValueError) as e:
        read_mapping(deep)
    _one_line(e.value, deep, "nested more than")
    dup = _write(
        tmp_path, "dup.json", '{"reactive_all_mapping": [["a", "b", [["c", "d"]]]], "reactive_all_mapping": []}'
    )
    with pytest.raises(ValueError) as e:
        read_mapping(dup)
    _one_line(e.value, dup, "duplicate key 'reactive_all_mapping'")


def test_a_duplicated_mapping_key_is_refused_not_overwritten(tmp_path):
    """NAVSIM's mapping YAML with a key twice: refused (safe_load kept the last value without a word)."""
    path = _write(tmp_path, "m.yaml", "reactive_all_mapping:\n- [a, b, [[c, d]]]\nreactive_all_mapping: []\n")
    with pytest.raises(ValueError) as e:
        read_mapping(path)
    _one_line(e.value, path, "line 3", "duplicate key")


# ------------------------------------------------------------------------------------------- billion laughs
def test_billion_laughs_agent_yaml_answers_in_one_line_under_a_memory_limit(tmp_path):
    """``drivedpo evaluate --agent lol.yaml`` in a child capped at 1 GiB of address space: one line, exit 2 (was:
    memory growing without bound). The wall time is printed by the reliability report, not asserted here; the
    timeout only turns a hang into a failure."""
    path = _write(tmp_path, "lol.yaml", billion_laughs())
    code = textwrap.dedent(f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        from navsim_drivedpo.cli.main import main
        sys.exit(main(["evaluate", "--agent", {path!r}, "--scenes", {str(tmp_path)!r}, "--out",
                       {str(tmp_path / "out")!r}]))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("drivedpo: error: "), r.stderr
    assert path in r.stderr and "aliases count as the nodes they repeat" in r.stderr
    assert "MemoryError" not in r.stderr and not (tmp_path / "out").exists()


def test_aliases_within_the_bound_still_load_as_safe_load_reads_them():
    text = "base: &b {x: 1, y: [1, 2]}\nd:\n  <<: *b\n  y: 3\ne: *b\nf: [*b, *b]\n"
    assert parse_yaml_text(text, _err("t.yaml")) == yaml.safe_load(text)
    # the alias counts as the nodes it repeats: 4 + 4 + 2 * 4 ... refused under a tight bound
    with pytest.raises(ConfigFileError, match="aliases count"):
        parse_yaml_text(text, _err("t.yaml"), max_nodes=12)


# ------------------------------------------------------------------------------------------- valid files unchanged
def test_valid_yaml_reads_exactly_as_safe_load():
    docs = [
        "a: 1\nb: [1, 2.5, yes, no, null, ~, '3', 1e3, 1.0e3, 0x1f, 2026-12-25]\nc: {d: e}\n",
        "- [a, b]\n- {x: -1.5}\n- ''\n- !!str 12\n- !!float 3\n",
        "",
        "just a string\n",
    ]
    for d in docs:
        assert parse_yaml_text(d, _err("t.yaml")) == yaml.safe_load(d), d


def test_shipped_agent_yamls_and_every_yaml_of_the_repo_read_as_safe_load():
    paths = [shipped_agent_yaml("drivedpo_agent"), shipped_agent_yaml("drivedpo_agent_light")]
    for dirpath, _, files in os.walk(os.path.join(ROOT, "configs")):
        paths += [os.path.join(dirpath, f) for f in files if f.endswith((".yaml", ".yml"))]
    for p in paths:
        with open(p) as fh:
            assert read_config_file(p) == yaml.safe_load(fh), p


# ------------------------------------------------------------------------------------------- agent YAML keys
def test_unknown_keys_and_args_in_an_agent_yaml_are_one_line(tmp_path):
    light = shipped_agent_yaml("drivedpo_agent_light")
    with open(light) as fh:
        base = fh.read()
    p = _write(tmp_path, "a.yaml", base + "bogus_key: 1\n")
    with pytest.raises(ConfigTargetError) as e:
        agent_from_yaml(p)
    _one_line(e.value, p, "key 'bogus_key'", "not an argument of DriveDPOAgent")
    p = _write(tmp_path, "b.yaml", base + "_args_: [1, 2]\n")
    with pytest.raises(ConfigTargetError) as e:
        load_agent_yaml(p)
    _one_line(e.value, p, "key '_args_'", "positional")
    p = _write(
        tmp_path,
        "c.yaml",
        base.replace("trajectory_sampling:", "trajectory_sampling_old:") + "trajectory_sampling:\n"
        "  _target_: navsim_drivedpo.common.dataclasses.TrajectorySampling\n  bogus: 3\n",
    )
    with pytest.raises(ValueError) as e:
        load_agent_yaml(p)
    _one_line(e.value, p)


def test_cli_refuses_tags_unknown_keys_and_nesting_in_one_line(tmp_path, capsys):
    light = open(shipped_agent_yaml("drivedpo_agent_light")).read()
    for i, text in enumerate(
        (
            light + "x: !!python/object/new:os.system [echo]\n",
            light + "bogus_key: 1\n",
            light + "_args_: [1]\n",
            "_target_: navsim_drivedpo.agent.DriveDPOAgent\nconfig: " + "[" * 10_000 + "]" * 10_000 + "\n",
        )
    ):
        p = _write(tmp_path, f"a{i}.yaml", text)
        assert main(["evaluate", "--agent", p, "--scenes", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("drivedpo: error: ") and err.count("\n") == 1 and p in err, err
        assert "Traceback" not in err


def test_without_libyaml_the_pure_python_parser_gives_the_same_results(monkeypatch):
    docs = ["a: 1\nb: [1, 2.5, yes, null, '3']\nbase: &b {x: 1}\nd:\n  <<: *b\n  y: 3\n", "- [a, b]\n- {x: -1.5}\n"]
    with_c = [parse_yaml_text(d, _err("t.yaml")) for d in docs]
    if hasattr(yaml, "CSafeLoader"):
        monkeypatch.delattr(yaml, "CSafeLoader")
    assert [parse_yaml_text(d, _err("t.yaml")) for d in docs] == with_c == [yaml.safe_load(d) for d in docs]
    for body, needle in CASES.values():
        with pytest.raises(ConfigFileError) as e:
            parse_yaml_text(body, _err("t.yaml"))
        _one_line(e.value, "t.yaml")
