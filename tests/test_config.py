"""Configs: the shipped robot loads, bad values cannot exist."""

import dataclasses
import math
import re

import pytest

from racbot.server.config import (DEFAULT_CONFIG_PATH, RUNTIME_SECTIONS, ConfigError, ControllerConfig, RobotParams,
                                  bounds, config_from_mapping, default_config, flatten, load_config, with_changes)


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


def test_every_value_a_running_robot_may_change_has_a_physical_bound_the_shipped_robot_keeps():
    cfg = default_config()
    flat = flatten(cfg)
    runtime = {k for k, v in flat.items() if k.partition(".")[0] in RUNTIME_SECTIONS and not isinstance(v, bool)}
    assert set(bounds(cfg)) == runtime
    for key, (low, high, why) in bounds(cfg).items():
        assert low <= flat[key] <= high and low < high and why, key


@pytest.mark.parametrize(("change", "reason"), [
    # What another team's session did to blue/0 before config values had bounds (issue 13): all accepted.
    ({"limits.v_max_mps": 1e308}, "above 2: the robot's top speed"),
    ({"limits.v_max_mps": 10.0}, "above 2: the robot's top speed"),   # it then drove at 5.95 m/s
    ({"limits.d_max_mps2": 1e-9}, "below 1.333: braking from limits.v_max_mps must take at most 1.5 s"),
    ({"limits.d_max_mps2": 0.25}, "still within 2 s"),                 # its halt then took 3.95 s and 1.99 m
    ({"kinematic.k_x_ps": 1e9}, "above 25: a loop faster than the speed loop it drives"),
    ({"field.length_m": 1e6}, "above 24"),
    ({"adaptive.lambda_w_ps": 1e4}, "a quarter of the discrete loop's stability limit"),
    ({"kinematic.k_y_pm2": 1e7}, "damping"),
    ({"limits.a_max_mps2": 50.0}, "both wheels at robot.torque_max_nm"),
])
def test_a_write_beyond_a_physical_bound_is_refused_with_the_bound_and_its_reason(change, reason):
    cfg = default_config()
    with pytest.raises(ConfigError, match=re.escape(reason)):
        with_changes(cfg, change)
    assert with_changes(cfg, {}) == cfg  # nothing was changed by the refusal


def test_bounds_follow_the_robot_and_each_other():
    cfg = default_config()
    # A slower speed limit allows a softer deceleration (1.0 m/s at 0.7 m/s² stops in 1.43 s) ...
    slow = with_changes(cfg, {"limits.v_max_mps": 1.0, "limits.d_max_mps2": 0.7})
    assert slow.limits.d_max_mps2 == 0.7
    # ... and a faster robot (bigger wheels) a faster speed limit.
    big = cfg.replace(robot={"wheel_radius_m": 0.05, "body_radius_m": 0.09})
    assert with_changes(big, {"limits.v_max_mps": 3.5}).limits.v_max_mps == 3.5
    # The same file at a lower control rate must keep its speed loops inside the discrete limit.
    with pytest.raises(ConfigError, match="adaptive.lambda_w_ps = 30 is above 25"):
        dataclasses.replace(cfg, control_rate_hz=50.0)
