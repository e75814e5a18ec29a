"""ControlConfig validation: bad values are a ConfigError whose message names the field."""

from __future__ import annotations

import dataclasses
import math

import pytest

from swarm_agents.core.config import ConfigError, ControlConfig, MethodSpec, method_label


def test_defaults_are_the_documented_values() -> None:
    cfg = ControlConfig()
    assert (cfg.sigma_s, cfg.sigma_o, cfg.sigma_c) == (0.9, 0.9, 0.9)
    assert (cfg.r_safe_m, cfg.r_obs_m, cfg.r_comm_m) == (0.06, 0.23, 0.6)
    assert (cfg.gamma_s, cfg.gamma_o, cfg.gamma_c, cfg.alpha_mps, cfg.dt_s) == (2.0, 2.0, 2.0, 0.5, 0.033)
    assert cfg.eps_split == (0.475, 0.05, 0.475)
    assert cfg.conn_split == "fixed"


def test_config_is_frozen() -> None:
    cfg = ControlConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.sigma_s = 0.5  # type: ignore[misc]


@pytest.mark.parametrize("field", ["sigma_s", "sigma_o", "sigma_c"])
@pytest.mark.parametrize("value", [0.0, 1.0, -0.1, 1.5, math.nan])
def test_sigma_outside_open_unit_interval_is_rejected(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        ControlConfig(**{field: value})
    with pytest.raises(ConfigError, match=field):
        ControlConfig.from_mapping({field: value})


@pytest.mark.parametrize("field", ["r_safe_m", "r_obs_m", "r_comm_m", "alpha_mps", "obstacle_filter_m"])
@pytest.mark.parametrize("value", [-0.1, -1e-9, 0.0, math.inf, math.nan])
def test_negative_zero_or_nonfinite_radius_is_rejected(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        ControlConfig(**{field: value})


@pytest.mark.parametrize("field", ["gamma_s", "gamma_o", "gamma_c", "dt_s", "gain", "slack_weight", "admm_rho"])
def test_nonpositive_gain_is_rejected(field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        ControlConfig(**{field: -1.0})


@pytest.mark.parametrize("key", ["sigma", "R_c", "r_comm", "alpha"])
def test_unknown_key_is_rejected_and_named(key: str) -> None:
    with pytest.raises(ConfigError, match=f"^{key}: unknown"):
        ControlConfig.from_mapping({"sigma_s": 0.9, key: 0.5})


def test_unknown_override_is_rejected_and_named() -> None:
    with pytest.raises(ConfigError, match="bogus"):
        ControlConfig.from_mapping({}, bogus=1.0)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("sigma_s", "0.9"),
        ("r_comm_m", [0.6]),
        ("gamma_c", True),
        ("quirk2r", 1),
        ("discrete_margin", "yes"),
        ("admm_max_iter", 1.5),
        ("admm_max_iter", True),
        ("obstacles", "1,2"),
        ("eps_split", 0.5),
        ("rows", "bogus"),
        ("estimator", "ekf"),
        ("obstacles", [[1.0]]),
        ("eps_split", [0.5, 0.5, 0.5]),
    ],
    ids=lambda v: repr(v)[:20],
)
def test_wrong_type_or_value_is_rejected_and_named(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=f"^{key}:"):
        ControlConfig.from_mapping({key: value})


def test_from_mapping_converts_toml_values() -> None:
    cfg = ControlConfig.from_mapping({"sigma_s": 0.95, "gamma_c": 5, "obstacles": [[1, 0.75], [-1.0, -0.75]],
                                      "quirk2r": True, "admm_max_iter": 80}, r_comm_m=0.8, gain=None)
    assert cfg.sigma_s == 0.95
    assert cfg.gamma_c == 5.0 and isinstance(cfg.gamma_c, float)
    assert cfg.obstacles == ((1.0, 0.75), (-1.0, -0.75))
    assert cfg.quirk2r is True and cfg.admm_max_iter == 80
    assert cfg.r_comm_m == 0.8  # override applied
    assert cfg.gain == 1.0  # None override ignored


def test_override_wins_over_table() -> None:
    assert ControlConfig.from_mapping({"sigma_c": 0.8}, sigma_c=0.99).sigma_c == 0.99


def test_config_error_is_a_value_error() -> None:
    assert issubclass(ConfigError, ValueError)


def test_gamma_s_dt_above_one_is_rejected() -> None:
    """The discrete-time safety condition needs gamma_s dt <= 1."""
    with pytest.raises(ConfigError, match="gamma_s"):
        ControlConfig(gamma_s=40.0, dt_s=0.033)
    ControlConfig(gamma_s=30.0, dt_s=0.033)


def test_unknown_method_is_rejected_and_named() -> None:
    with pytest.raises(ConfigError, match="method"):
        MethodSpec.for_method("dec-mst", ControlConfig())


# ------------------------------------------------------------------- the graph reading and line of sight
def test_graph_reading_defaults_to_measured_and_heard_and_parses_both_readings() -> None:
    assert ControlConfig().graph == "measured-and-heard" and ControlConfig().los_radius_m == 0.0
    for reading in ("measured-and-heard", "measured"):
        assert ControlConfig.from_mapping({"graph": reading}).graph == reading
        assert ControlConfig.from_mapping({}, graph=reading).graph == reading
    assert ControlConfig.from_mapping({"los_radius_m": 0.2}).los_radius_m == 0.2
    assert ControlConfig.from_mapping({"los_radius_m": 0}).los_radius_m == 0.0


@pytest.mark.parametrize(("key", "value"), [("graph", "heard"), ("graph", 1), ("graph", ""), ("los_radius_m", -0.1),
                                            ("los_radius_m", math.inf), ("los_radius_m", True),
                                            ("los_radius_m", "0.2")])
def test_bad_graph_reading_or_los_radius_is_one_line_naming_the_field(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=f"^{key}:") as err:
        ControlConfig.from_mapping({key: value})
    assert "\n" not in str(err.value)


def test_dec_lct_refuses_the_measured_reading_in_one_line() -> None:
    cfg = ControlConfig(graph="measured")
    with pytest.raises(ConfigError, match=r'^graph: "measured" is for the central methods') as err:
        MethodSpec.for_method("dec-lct", cfg)
    assert "\n" not in str(err.value) and "measured-and-heard" in str(err.value)
    for method in ("central-lct", "mccst", "fixed-lct", "fixed-graph", "nominal"):
        MethodSpec.for_method(method, cfg)
    MethodSpec.for_method("dec-lct", ControlConfig())


@pytest.mark.parametrize(("method", "flag", "safety_z", "label"), [
    ("mccst", False, False, "mccst"),
    ("mccst", True, True, "mccst-uncertain"),
    ("mccst-uncertain", False, True, "mccst-uncertain"),
    ("mccst-uncertain", True, True, "mccst-uncertain"),
    ("central-lct", True, True, "central-lct"),
])
def test_mccst_both_ways_by_name(method: str, flag: bool, safety_z: bool, label: str) -> None:
    """MCCST's safety rows are deterministic (z = 0) unless asked for by method name or by the flag, and the
    label a run records says which of the two ran."""
    cfg = ControlConfig(mccst_uncertain_safety=flag)
    spec = MethodSpec.for_method(method, cfg)
    assert spec.safety_z is safety_z
    assert spec.conn_rows == ("deterministic" if method.startswith("mccst") else "certified")
    assert method_label(method, cfg) == label
