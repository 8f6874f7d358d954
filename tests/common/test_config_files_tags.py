"""A bad value under an explicit YAML tag is one ConfigFileError naming the file, the key and the value, never a
KeyError / AttributeError / IndexError out of PyYAML's constructors."""

import pytest

from navsim_drivedpo.common.config_files import parse_yaml_text, read_config_file
from navsim_drivedpo.common.errors import ConfigFileError


@pytest.mark.parametrize(
    "text, value",
    [
        ("a: !!bool maybe\n", "'maybe'"),
        ('a: !!bool ""\n', "''"),
        ("a: !!timestamp x\n", "'x'"),
        ('a: !!int ""\n', "''"),
        ("a: !!int x\n", "'x'"),
    ],
)
def test_bad_tagged_value_is_a_config_error(tmp_path, text, value):
    path = tmp_path / "c.yaml"
    path.write_text("ok: 1\n" + text)
    with pytest.raises(ConfigFileError) as e:
        read_config_file(str(path), what="test config")
    tag = text.split("!!")[1].split()[0]
    assert str(e.value).startswith(f"{path}: key 'a': line 2: bad {tag} {value}")


def test_good_tagged_values_still_parse():
    def err(key, reason):
        return ValueError(f"{key}: {reason}")

    assert parse_yaml_text("a: !!bool yes\nb: !!int '12'\nc: !!float 1.5\n", err) == {"a": True, "b": 12, "c": 1.5}
