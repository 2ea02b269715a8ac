"""config.toml loading is strict and the shipped file documents exactly the defaults."""

from __future__ import annotations

from pathlib import Path

import pytest

from mocapfilter.daemon.config import SCHEMA, ConfigError, defaults, load_config

ROOT_CONFIG = Path(__file__).resolve().parents[1] / "config.toml"


def test_shipped_config_equals_the_built_in_defaults():
    assert load_config(ROOT_CONFIG) == defaults()


def test_every_key_is_documented_in_the_shipped_file():
    text = ROOT_CONFIG.read_text()
    for section, keys in SCHEMA.items():
        assert f"[{section}]" in text
        for name in keys:
            assert f"\n{name} = " in text, f"[{section}].{name} missing from config.toml"


@pytest.mark.parametrize("body, words", [
    ("[stream]\nfsp = 30\n", "[stream].fsp: unknown key"),
    ("[strem]\nfps = 30\n", "unknown section [strem]"),
    ("[stream]\nfps = 'fast'\n", "[stream].fps: expected float, got str"),
    ("[stream]\nfps = 500\n", "[stream].fps: 500.0 is out of range"),
    ("[logging]\nlevel = 'LOUD'\n", "[logging].level: 'LOUD' is not one of"),
    ("[stream\nfps = 30\n", "not valid TOML"),
    ("stream = 3\n", "stream must be a [section]"),
])
def test_bad_config_names_the_file_and_the_key(tmp_path, body, words):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value)
    assert words in str(info.value)


def test_integers_are_accepted_for_float_keys(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text("[stream]\nfps = 60\n")
    assert load_config(path)["stream"]["fps"] == 60.0
