"""Config loading: defaults, dotted-path errors with suggestions, TOML round trip, secrets."""

from __future__ import annotations

import tomllib

import pytest
from pydantic import BaseModel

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


def test_non_utf8_file_is_a_one_line_config_error(tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes("[camera]\nid = 'kamera-\u00e4'\n".encode("latin-1"))
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    msg = str(exc.value)
    assert "\n" not in msg and str(f) in msg and "not UTF-8" in msg and "0xe4" in msg


@pytest.mark.parametrize("toml, path", [
    ("[camera]\nfps = inf", "camera.fps"),
    ("[camera]\nfps = nan", "camera.fps"),
    ("[train]\nsteps = 1e12", "train.steps"),
    ("[camera]\nwidth = 100000\nheight = 100000", "camera.width"),
    ("[supervisor.budgets]\nmove_timeout_s = inf", "supervisor.budgets.move_timeout_s"),
    ("[train.lr]\nmeans = -inf", "train.lr.means"),
    ("[arm]\ncyclic_rate_hz = 1e9", "arm.cyclic_rate_hz"),
    ("[train.densify]\nmax_gaussians = 1e12", "train.densify.max_gaussians"),
])
def test_infinite_and_absurd_values_are_refused_at_load(tmp_path, toml, path):
    f = tmp_path / "c.toml"
    f.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert f"{path}:" in str(exc.value)


def test_bounds_are_documented_in_the_field_descriptions():
    """Every upper bound a field enforces is stated in its description (what `config show` users read)."""
    from annotated_types import Le

    def walk(model, prefix=""):
        for name, field in model.model_fields.items():
            ann = field.annotation
            if isinstance(ann, type) and issubclass(ann, BaseModel):
                yield from walk(ann, f"{prefix}{name}.")
                continue
            for meta in field.metadata:
                if isinstance(meta, Le):
                    yield f"{prefix}{name}", meta.le, field.description or ""

    bounded = list(walk(NbsConfig))
    assert {"camera.width", "camera.fps", "train.steps", "train.densify.max_gaussians"} <= {p for p, _, _ in bounded}
    for path, le, desc in bounded:
        if le == 1 or path == "sim.sensor.grazing_angle_deg" or path.endswith(("fov_deg", "polar_max_deg")):
            continue  # fractions and angles: the unit says it
        shown = {str(le), f"{le:g}", f"{le:_}", f"{le:.0e}".replace("e+0", "e").replace("e+", "e")}
        assert any(s in desc for s in shown), f"{path}: bound {le} not in {desc!r}"


def test_largest_allowed_values_still_load():
    cfg = parse_config({"camera": {"width": 8192, "height": 8192, "fps": 1000}, "train": {"steps": 10_000_000}})
    assert cfg.camera.width == 8192 and cfg.train.steps == 10_000_000
