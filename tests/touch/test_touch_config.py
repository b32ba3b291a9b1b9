"""The touch config section and the tactile tool frame: defaults, consistency checks, dotted errors."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import NbsConfig, config_to_toml, parse_config
from nbs_edge.errors import ConfigError


def test_defaults_of_the_issue():
    cfg = NbsConfig()
    assert cfg.touch.approach_speed_m_s == 0.01 and cfg.touch.max_overtravel_m == 0.01
    assert cfg.touch.strategy == "fisher-touch" and cfg.tactile.depth_model_path is None
    T = np.asarray(cfg.hand_eye.T_tcp_tactile)
    assert np.allclose(T, np.asarray(cfg.sim.tactile.T_tcp_sensor))  # the twin's true gel pose by default
    assert "[touch]" in config_to_toml(cfg)


@pytest.mark.parametrize("data, needle", [
    ({"touch": {"contact_threshold": 0.01}}, "touch.max_press_depth_m: Value error, contact_threshold"),
    ({"touch": {"approach_speed_m_s": 0.2}}, "touch.max_speed_m_s: Value error, approach_speed_m_s"),
    ({"touch": {"strategy": "fisher-depth"}}, "touch.strategy"),
    ({"touch": {"aproach_speed_m_s": 0.01}}, "did you mean 'approach_speed_m_s'"),
    ({"hand_eye": {"T_tcp_tactile": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]}},
     "hand_eye.T_tcp_tactile: Value error, rotation block is not orthonormal"),
])
def test_inconsistent_touch_config_is_a_dotted_config_error(data, needle):
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert needle in str(exc.value)
