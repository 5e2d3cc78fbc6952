"""Configs: the shipped robot loads, bad values cannot exist."""

import math

import pytest

from racbot.server.config import (DEFAULT_CONFIG_PATH, ConfigError, ControllerConfig, RobotParams,
                                  config_from_mapping, default_config, load_config)


def test_the_shipped_robot_loads_with_real_looking_values():
    cfg = default_config()
    r = cfg.robot
    assert 2.4 <= r.mass_kg <= 2.8 and 2 * r.body_radius_m <= 0.18
    assert r.wheel_base_m / 2 <= r.body_radius_m
    # Both wheels at the torque limit: an acceleration a carpet can take (< 1 g).
    assert 3.0 < r.force_max_n / r.mass_kg < 9.81
    assert cfg == load_config(DEFAULT_CONFIG_PATH)


def test_a_partial_file_keeps_the_defaults(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text("[robot]\nmass_kg = 2.7\n[kinematic]\nk_x_ps = 4\n")
    cfg = load_config(path)
    assert cfg.robot.mass_kg == 2.7 and cfg.kinematic.k_x_ps == 4.0
    assert cfg.limits == ControllerConfig().limits


@pytest.mark.parametrize("table, message", [
    ({"robot": {"mass_kg": -1.0}}, "mass_kg must be > 0"),
    ({"robot": {"mass_kg": math.nan}}, "must be finite"),
    ({"robot": {"mass_kg": "heavy"}}, "must be a number"),
    ({"robot": {"masss_kg": 2.0}}, "unknown keys: masss_kg"),
    ({"robots": {}}, "unknown config tables: robots"),
    ({"robot": {"encoder_counts_per_rev": 1.5}}, "must be an integer"),
    ({"adaptive": {"enabled": 1}}, "must be true or false"),
    ({"robot": {"wheel_base_m": 0.3}}, "wheels must fit"),
])
def test_bad_values_are_refused_with_the_field_named(table, message):
    with pytest.raises(ConfigError, match=message):
        config_from_mapping(table)


def test_configs_are_frozen():
    with pytest.raises(AttributeError):
        RobotParams().mass_kg = 3.0  # type: ignore[misc]


def test_replace_validates_too():
    cfg = default_config()
    assert cfg.replace(limits={"v_max_mps": 1.0}).limits.v_max_mps == 1.0
    with pytest.raises(ConfigError):
        cfg.replace(limits={"v_max_mps": 0.0})


def test_flat_view_and_runtime_changes():
    from racbot.server.config import flatten, with_changes
    cfg = default_config()
    flat = flatten(cfg)
    assert flat["robot.mass_kg"] == cfg.robot.mass_kg and flat["limits.v_max_mps"] == cfg.limits.v_max_mps
    changed = with_changes(cfg, {"kinematic.k_x_ps": 4.0, "limits.v_max_mps": 1.5})
    assert changed.kinematic.k_x_ps == 4.0 and changed.limits.v_max_mps == 1.5
    with pytest.raises(ConfigError, match="cannot change while the robot runs"):
        with_changes(cfg, {"robot.mass_kg": 3.0})
    with pytest.raises(ConfigError, match="unknown config key"):
        with_changes(cfg, {"kinematics.k_x_ps": 3.0})
    with pytest.raises(ConfigError, match="must be > 0"):
        with_changes(cfg, {"limits.v_max_mps": -1.0})
