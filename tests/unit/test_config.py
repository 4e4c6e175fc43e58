"""Config loading: bad values are refused with key, value and range; unknown keys are errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.config import ConfigError, config_from_dict, load_config


def test_vehicle_file_loads_and_differs_from_nothing() -> None:
    cfg = load_config()
    assert cfg.vehicle.hull.length_m == 3.6
    assert cfg.environment.current.direction_deg == 100.0


def test_out_of_range_value_names_key_value_and_range() -> None:
    with pytest.raises(ConfigError) as e:
        config_from_dict({"vehicle": {"hull": {"length_m": -2.0}}})
    msg = str(e.value)
    assert "vehicle.hull.length_m" in msg
    assert "-2.0" in msg
    assert "(0.3, 20.0]" in msg and " m" in msg


def test_unknown_key_is_an_error_not_ignored() -> None:
    with pytest.raises(ConfigError, match=r"unknown key 'vehicle\.hull\.lenght_m'"):
        config_from_dict({"vehicle": {"hull": {"lenght_m": 3.0}}})


def test_wrong_type_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"sensors\.gps\.rate_hz"):
        config_from_dict({"sensors": {"gps": {"rate_hz": "fast"}}})


def test_profiles_layer_over_the_base(tmp_path: Path) -> None:
    prof = tmp_path / "fast.toml"
    prof.write_text("[control]\nthruster_rpm = 718.0\n[sim]\nseed = 7\n")
    cfg = load_config(profiles=[str(prof)])
    assert cfg.control.thruster_rpm == 718.0
    assert cfg.sim.seed == 7
    assert cfg.vehicle.hull.length_m == 3.6  # untouched by the profile


def test_bad_toml_and_missing_file_are_clear(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


def test_shipped_profiles_are_valid() -> None:
    for name in ("sitl", "vehicle"):
        load_config(profiles=[name])


@pytest.mark.parametrize(("links", "key", "value", "bounds"), [
    ({"mti": {"retries": 0}}, "links.mti.retries", "0", "allowed [1, 20] -"),
    ({"gps": {"stale_timeout_s": 0.05}}, "links.gps.stale_timeout_s", "0.05", "allowed (0.1, 600.0] s"),
    ({"autopilot": {"command_rate_hz": 500.0}}, "links.autopilot.command_rate_hz", "500.0", "allowed (1.0, 100.0] Hz"),
    ({"autopilot": {"rudder": {"pwm_max": 2500}}}, "links.autopilot.rudder.pwm_max", "2500", "allowed [800, 2200] us"),
    ({"autopilot": {"emulator": {"sysid": 0}}}, "links.autopilot.emulator.sysid", "0", "allowed [1, 255] -"),
])
def test_the_drivers_link_sections_are_refused_in_the_apps_terms(links: dict, key: str, value: str,
                                                                   bounds: str) -> None:
    """GIVEN a bad value in a driver's own section (declared below the drivers, composed under ``links``) THEN
    the refusal names the full key, the value and the allowed range with its unit, as for any other section."""
    with pytest.raises(ConfigError) as e:
        config_from_dict({"links": links})
    msg = str(e.value)
    assert f"key {key!r}: value {value}" in msg and bounds in msg, msg


def test_the_autopilot_section_is_the_drivers_and_its_validators_still_hold() -> None:
    """GIVEN the app's ``links.autopilot`` THEN the driver takes it as its own settings (a subclass: the
    emulator and nav feed tables beside them), and the PWM order and distinct channels are still checked."""
    from drivers.vocab.link_settings import AutopilotLinkConfig, GpsLinkConfig, MtiLinkConfig

    cfg = load_config()
    assert isinstance(cfg.links.autopilot, AutopilotLinkConfig)
    assert isinstance(cfg.links.gps, GpsLinkConfig) and isinstance(cfg.links.mti, MtiLinkConfig)
    with pytest.raises(ConfigError, match=r"links\.autopilot\.rudder.*pwm_min < pwm_trim < pwm_max"):
        config_from_dict({"links": {"autopilot": {"rudder": {"pwm_trim": 1000}}}})
    with pytest.raises(ConfigError, match=r"links\.autopilot.*distinct channels"):
        config_from_dict({"links": {"autopilot": {"rudder": {"channel": 3}}}})
