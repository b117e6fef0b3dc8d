"""Config schema and loader: every problem reported at once with file, line and YAML path."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from companion.config import CompanionConfig, ConfigError, default_config_path, load_config, loads_config, to_plain


def test_shipped_defaults_load_and_match_the_schema():
    cfg = load_config(default_config_path())
    assert cfg == CompanionConfig()


def test_shipped_defaults_spell_out_every_key():
    shipped = yaml.safe_load(default_config_path().read_text())
    assert shipped == to_plain(CompanionConfig())


def test_minimal_file_takes_defaults():
    assert loads_config("version: 1\n") == CompanionConfig()


def test_every_problem_is_reported_with_line_and_path():
    text = "version: 1\nforecast:\n  horizon_s: fast\n  bogus: 3\nmpc:\n  control_steps: 1.5\nvision:\n  detector: sift\n"
    with pytest.raises(ConfigError) as exc:
        loads_config(text, "site.yaml")
    problems = {(p.line, p.path) for p in exc.value.problems}
    assert problems == {(3, "forecast.horizon_s"), (4, "forecast.bogus"), (6, "mpc.control_steps"), (8, "vision.detector")}
    assert all(p.file == "site.yaml" for p in exc.value.problems)
    assert "site.yaml:4: forecast.bogus: unknown key" in str(exc.value)


def test_bool_is_not_a_number_and_int_is_a_float():
    with pytest.raises(ConfigError) as exc:
        loads_config("version: 1\nmpc:\n  prediction_steps: true\n")
    assert exc.value.problems[0].path == "mpc.prediction_steps"
    assert loads_config("version: 1\nmpc:\n  wait_height_m: 2\n").mpc.wait_height_m == 2.0


def test_validate_rules_and_version():
    with pytest.raises(ConfigError) as exc:
        loads_config("version: 3\nmpc:\n  prediction_steps: 10\n  control_steps: 40\n")
    paths = {p.path for p in exc.value.problems}
    assert paths == {"version", "mpc.control_steps"}


def test_missing_version_and_bad_yaml():
    with pytest.raises(ConfigError) as exc:
        loads_config("mpc: {}\n")
    assert [p.path for p in exc.value.problems] == ["version"]
    with pytest.raises(ConfigError) as exc:
        loads_config("version: 1\nmpc: [\n", "x.yaml")
    assert "not valid YAML" in exc.value.problems[0].message


def test_nested_list_of_dataclasses():
    with pytest.raises(ConfigError) as exc:
        loads_config("version: 1\nvision:\n  pad_tags:\n    - {id: 3, size_m: 0.4}\n    - {id: 3, size_m: -1}\n")
    paths = {p.path for p in exc.value.problems}
    assert paths == {"vision.pad_tags", "vision.pad_tags[1].size_m"}
    cfg = loads_config("version: 1\nvision:\n  pad_tags:\n    - {id: 3, size_m: 0.4, x_m: 0.1}\n    - {id: 4}\n")
    assert [t.id for t in cfg.vision.pad_tags] == [3, 4] and cfg.vision.pad_tags[0].x_m == 0.1


def test_unreadable_file(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "nope.yaml")
    assert "nope.yaml" in str(exc.value)


def test_check_config_cli_exit_codes(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("version: 1\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nsafety:\n  deadman_s: -1\n  nonsense: 1\n")
    ok = subprocess.run([sys.executable, "-m", "companion", "check-config", str(good)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    res = subprocess.run([sys.executable, "-m", "companion", "check-config", str(bad)], capture_output=True, text=True)
    assert res.returncode == 2
    assert "bad.yaml:3: safety.deadman_s: must be > 0" in res.stderr
    assert "bad.yaml:4: safety.nonsense: unknown key" in res.stderr
