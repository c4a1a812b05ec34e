"""Settings: validated at load, errors name the file and field, instances match services/."""

from __future__ import annotations

from pathlib import Path

import pytest

from handover.cli.common import register_services
from handover.config import (
    ConfigError,
    apply_overrides,
    effective_settings_toml,
    load_settings,
    parse_override,
    registered_instances,
)
from handover.transport.zenoh_config import ZenohSettings, settings_from_args

REPO = Path(__file__).resolve().parents[1]
register_services()


@pytest.mark.parametrize("name", sorted(registered_instances()))
def test_each_instance_matches_its_services_folder(name: str) -> None:
    from_file, _ = load_settings(REPO / "services" / name / "config.toml")
    built_in, _ = load_settings(name)
    assert from_file == built_in


@pytest.mark.parametrize("name", sorted(registered_instances()))
def test_each_services_file_lists_every_default_as_handover_config_prints_it(name: str) -> None:
    """The files say they are the full defaults: a new setting must show up in them."""
    text = (REPO / "services" / name / "config.toml").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#")).strip()
    built_in, _ = load_settings(name)
    assert body == effective_settings_toml(built_in).strip(), (
        f"services/{name}/config.toml is not the full defaults: regenerate its settings with "
        f"`handover config {name}` below its comment header"
    )


def test_unknown_key_is_an_error_naming_file_and_field(tmp_path: Path) -> None:
    p = tmp_path / "f.toml"
    p.write_text(
        'service = "fusion"\nname = "fusion"\ndeployment = "simulation"\n'
        '[fusion]\nmethd = "kalman"\n'
    )
    with pytest.raises(ConfigError, match=r"(?s)f\.toml.*fusion\.methd"):
        load_settings(p)


def test_bad_values_and_kinds(tmp_path: Path) -> None:
    p = tmp_path / "g.toml"
    p.write_text(
        'service = "fusion"\nname = "fusion"\ndeployment = "simulation"\nheartbeat_hz = -1\n'
    )
    with pytest.raises(ConfigError, match="heartbeat_hz"):
        load_settings(p)
    p.write_text('service = "teleporter"\nname = "x"\ndeployment = "real"\n')
    with pytest.raises(ConfigError, match=r"must be one of .*fusion"):
        load_settings(p)
    p.write_text("not toml = = =")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(p)
    with pytest.raises(ConfigError, match=r"instances: .*kinect_top"):
        load_settings("no_such_instance")
    with pytest.raises(ConfigError, match="no such settings file"):
        load_settings(tmp_path / "missing.toml")


def test_overrides_parse_toml_values() -> None:
    assert parse_override("fusion.method=kalman") == (["fusion", "method"], "kalman")
    assert parse_override("rate_hz=50") == (["rate_hz"], 50)
    assert parse_override("x.y=[1, 2]") == (["x", "y"], [1, 2])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_override("oops")
    assert apply_overrides({"a": {"b": 1}}, ["a.c=2"]) == {"a": {"b": 1, "c": 2}}
    s, _ = load_settings("fusion", ["fusion.method=kalman", "fusion.staleness_ms=50"])
    assert s.fusion.method == "kalman" and s.fusion.staleness_ms == 50  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"fusion\.method"):
        load_settings("fusion", ["fusion.method=NOT VALID"])


def test_zenoh_precedence_file_env_cli() -> None:
    import argparse

    from handover.transport.zenoh_config import add_zenoh_args

    ap = argparse.ArgumentParser()
    add_zenoh_args(ap)
    base = ZenohSettings(connect=("tcp/10.0.0.1:7447",))
    env = {"HANDOVER_ZENOH_CONNECT": "tcp/10.0.0.2:7447,tcp/10.0.0.3:7447"}
    s = settings_from_args(ap.parse_args([]), base, env)
    assert s.connect == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")
    s = settings_from_args(ap.parse_args(["-e", "tcp/10.0.0.4:7447", "-m", "peer"]), base, env)
    assert s.connect == ("tcp/10.0.0.4:7447",) and s.mode == "peer"
    assert not s.multicast_scouting
    pairs = dict(s.to_json5_pairs())
    assert pairs["scouting/multicast/enabled"] == "false"
    with pytest.raises(ValueError, match="no known scheme"):
        ZenohSettings(connect=("10.0.0.1:7447",))
    with pytest.raises(ValueError, match="KEY:JSON5"):
        settings_from_args(ap.parse_args(["--cfg", "nocolon"]), base, {})


@pytest.mark.parametrize(
    "settings",
    [
        ZenohSettings(),
        ZenohSettings(mode="peer", connect=("tcp/127.0.0.1:7447",), listen=("tcp/0.0.0.0:7450",)),
        ZenohSettings(
            connect=("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"),
            multicast_scouting=True,
            extra={"transport/link/tx/lease": "3000"},
        ),
    ],
)
def test_zenoh_settings_given_as_flags_come_back_the_same(
    settings: ZenohSettings, tmp_path: Path
) -> None:
    import argparse

    from handover.transport.zenoh_config import add_zenoh_args

    ap = argparse.ArgumentParser()
    add_zenoh_args(ap)
    assert settings_from_args(ap.parse_args(settings.to_args()), env={}) == settings
    # over a base that says otherwise (a settings file's [zenoh] table), the flags still win
    (tmp_path / "z.json5").write_text("{}")
    base = ZenohSettings(multicast_scouting=True, connect=("tcp/10.9.9.9:7447",))
    with_file = settings.merged(config_file=tmp_path / "z.json5")
    back = settings_from_args(ap.parse_args(with_file.to_args()), base, env={})
    assert back == with_file


def test_zenoh_settings_with_no_connect_endpoint_cannot_be_flags() -> None:
    with pytest.raises(ValueError, match="without -e a process connects to"):
        ZenohSettings(mode="router", connect=(), listen=("tcp/0.0.0.0:7447",)).to_args()


def test_a_settings_file_must_say_which_deployment_it_is(tmp_path: Path) -> None:
    p = tmp_path / "f.toml"
    p.write_text('service = "fusion"\nname = "fusion"\n')
    with pytest.raises(ConfigError, match=r'f\.toml: say which deployment .*"real".*"simulation"'):
        load_settings(p)


@pytest.mark.parametrize("name", ["kinect_top", "kinect_bottom", "fusion", "planner", "arm_ctrl"])
def test_each_real_settings_file_is_real_and_simulates_nothing(name: str) -> None:
    s, _ = load_settings(REPO / "services" / name / "real.toml")
    assert s.deployment == "real" and s.simulated_parts() == []
    sim, _ = load_settings(REPO / "services" / name / "config.toml")
    assert sim.deployment == "simulation" and sim.simulated_parts()


def test_log_level_choices_are_listed(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"log_level.*'DEBUG', 'INFO', 'WARNING' or 'ERROR'"):
        load_settings("fusion", ["log_level=LOUD"])
