"""Config loading: defaults, dotted-path errors with suggestions, TOML round trip, secrets."""

from __future__ import annotations

import tomllib

import pytest

from nbs_edge.config import NbsConfig, config_to_toml, load_config, parse_config
from nbs_edge.errors import ConfigError


def test_defaults_need_no_file():
    cfg = load_config(None)
    assert cfg.camera.type == "sim" and cfg.fisher.lambda_ == pytest.approx(1e-6)
    assert cfg.recording.chunk_size_bytes <= 1 << 20


def test_unknown_key_names_dotted_path_and_suggestion():
    with pytest.raises(ConfigError) as exc:
        parse_config({"camera": {"typ": "sim"}})
    assert "camera.typ: unknown key; did you mean 'type'?" in str(exc.value)


def test_nested_typo_and_unknown_section():
    with pytest.raises(ConfigError) as exc:
        parse_config({"train": {"losses": {"ssmi": 0.2}}, "camrea": {}})
    msg = str(exc.value)
    assert "train.losses.ssmi: unknown key; did you mean 'ssim'?" in msg
    assert "camrea: unknown key; did you mean 'camera'?" in msg


def test_unknown_key_without_close_match_lists_valid_keys():
    with pytest.raises(ConfigError) as exc:
        parse_config({"safety": {"zzzzzz": 1}})
    assert "safety.zzzzzz: unknown key; valid keys:" in str(exc.value)
    assert "heartbeat_timeout_s" in str(exc.value)


@pytest.mark.parametrize("data, path", [
    ({"arm": {"port": 70000}}, "arm.port"),
    ({"camera": {"width": "wide"}}, "camera.width"),
    ({"fisher": {"strategy": "fisher-colour"}}, "fisher.strategy"),
    ({"supervisor": {"budgets": {"selection_budget_s": -1}}}, "supervisor.budgets.selection_budget_s"),
    ({"hand_eye": {"T_tcp_camera": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}, "hand_eye.T_tcp_camera"),
    ({"recording": {"chunk_size_bytes": 4 << 20}}, "recording.chunk_size_bytes"),
])
def test_bad_values_name_their_path(data, path):
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert f"{path}:" in str(exc.value)


def test_fisher_lambda_alias():
    assert parse_config({"fisher": {"lambda": 1e-3}}).fisher.lambda_ == pytest.approx(1e-3)


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera\ntype = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_toml_round_trip_is_identity(tmp_path):
    cfg = parse_config({"camera": {"width": 320, "height": 240}, "train": {"steps": 77}, "fisher": {"lambda": 0.5}})
    text = config_to_toml(cfg)
    f = tmp_path / "c.toml"
    f.write_text(text)
    again = load_config(f)
    assert again == cfg
    assert tomllib.loads(text)["fisher"]["lambda"] == 0.5


def test_secrets_are_masked_and_env_is_used(monkeypatch):
    cfg = parse_config({"arm": {"type": "kortex", "username": "operator", "password": "s3cret-pw"}})
    text = config_to_toml(cfg)
    assert "s3cret-pw" not in text and "operator" not in text
    assert "s3cret-pw" not in repr(cfg)
    assert cfg.arm.credentials() == ("operator", "s3cret-pw")
    env_cfg = NbsConfig()
    monkeypatch.setenv("NBS_KORTEX_USERNAME", "u1")
    monkeypatch.setenv("NBS_KORTEX_PASSWORD", "p1")
    assert env_cfg.arm.credentials() == ("u1", "p1")
    monkeypatch.delenv("NBS_KORTEX_PASSWORD")
    with pytest.raises(ConfigError, match="credentials"):
        env_cfg.arm.credentials()


def test_overrides_merge_deeply(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[train]\nsteps = 5\n[train.losses]\nssim = 0.3\n")
    cfg = load_config(f, overrides={"train": {"losses": {"rgb_l1": 0.7}}})
    assert cfg.train.steps == 5 and cfg.train.losses.ssim == 0.3 and cfg.train.losses.rgb_l1 == 0.7
