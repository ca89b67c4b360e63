"""Config validation: every problem names its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import apply_overrides, config_from_mapping, load_config
from companion.errors import ConfigError

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "selfprotect.toml"


def _base() -> dict[str, object]:
    return {"mode": "protect", "scanner": [{"name": "front", "tcp": "127.0.0.1:2111"}]}


def test_minimal_config_is_valid() -> None:
    c = config_from_mapping(_base())
    assert c.mode == "protect"
    assert c.scanner[0].tcp == "127.0.0.1:2111"
    assert c.autopilot.component_id == 196


def test_shipped_example_is_valid() -> None:
    c = load_config(DEPLOY)
    assert c.scanner[0].port == "/dev/lms291"
    assert c.recording.dir.startswith("/var/lib/selfprotect")


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"mdoe": "protect"}, "unknown key 'mdoe' (did you mean 'mode'?)"),
        ({"mode": "attack"}, "mode must be 'monitor' or 'protect'"),
        ({"autopilot": {"heartbeat_timout_s": 1}}, "'autopilot.heartbeat_timout_s'"),
        ({"autopilot": {"heartbeat_timeout_s": -1}}, "autopilot.heartbeat_timeout_s must be > 0"),
        ({"autopilot": {"url": "http://x"}}, "autopilot.url must start with"),
        (
            {"recording": {"chunk_size_bytes": "big"}},
            "recording.chunk_size_bytes must be an integer",
        ),
        ({"scanner": [{"tcp": "nohost"}]}, "scanner[0].tcp must be HOST:PORT"),
        ({"scanner": [{"port": "/dev/x", "baud": 1234}]}, "scanner[0].baud must be one of"),
        ({"scanner": [{"port": "/dev/x", "tcp": "a:1"}]}, "set exactly one of"),
        ({"scanner": [{"port": "/dev/x", "position_body_m": [1, 2]}]}, "position_body_m must be"),
        ({"scanner": [{"port": "/dev/x", "nod": {"period_s": 0}}]}, "scanner[0].nod.period_s"),
        ({"health": {"command_hold_s": True}}, "health.command_hold_s must be a number"),
        (
            {"scanner": [{"port": "/dev/x", "measuring_mode": 0x07}]},
            "scanner[0].measuring_mode must be one of 0x00",
        ),
    ],
)
def test_errors_name_the_key(patch: dict[str, object], needle: str) -> None:
    table = _base() | patch
    with pytest.raises(ConfigError) as info:
        config_from_mapping(table)
    assert needle in str(info.value)


def test_measuring_mode_reaches_the_client_options() -> None:
    # the remedy the client's refusal of an undecodable measuring mode names
    from companion.daemon.service import scanner_options

    table = _base() | {"scanner": [{"name": "front", "tcp": "a:1", "measuring_mode": 0x00}]}
    assert scanner_options(config_from_mapping(table).scanner[0]).measuring_mode == 0x00
    assert scanner_options(config_from_mapping(_base()).scanner[0]).measuring_mode is None


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('mode = "monitor"\n[autopilot]\nurll = "udpin:0.0.0.0:1"\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown key 'autopilot\.urll'.*'url'"):
        load_config(bad)
    bad.write_text("mode = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_overrides_apply_and_revalidate() -> None:
    c = config_from_mapping(_base())
    c2 = apply_overrides(
        c,
        mode="monitor",
        autopilot_url="udpout:127.0.0.1:9",
        scanner_port="/dev/ttyUSB3",
        record_dir="/tmp/rec",
    )
    assert c2.mode == "monitor"
    assert c2.autopilot.url == "udpout:127.0.0.1:9"
    assert c2.scanner[0].port == "/dev/ttyUSB3" and c2.scanner[0].tcp is None
    assert c2.recording.dir == "/tmp/rec"
    with pytest.raises(ConfigError, match="--mode"):
        apply_overrides(c, mode="fly")
    with pytest.raises(ConfigError, match=r"autopilot\.url"):
        apply_overrides(c, autopilot_url="bogus")


def test_protection_section_passes_through() -> None:
    c = config_from_mapping(_base() | {"protection": {"margin_m": 1.5}})
    assert dict(c.protection) == {"margin_m": 1.5}


def test_mavlink_parameters_follow_and_steer_the_settings() -> None:
    from companion.autopilot.parameters import ParameterStore
    from companion.daemon.stages import Solver, bind_parameters, build_stages

    cfg = config_from_mapping(_base() | {"protection": {"margin_m": 1.5, "horizon_s": 4.0}})
    stages = build_stages(cfg)
    store = ParameterStore()
    bind_parameters(store, stages, cfg)
    assert store["SP_ENABLE"] == 1.0 and store["SP_MARGIN_M"] == 1.5
    assert store["SP_HORIZON_S"] == 4.0
    solver = stages.pipeline.solve
    assert isinstance(solver, Solver)
    assert store.handle_set("SP_MARGIN_M", 3.0)[0].value == 3.0
    assert solver.config.margin_m == 3.0
    store.handle_set("SP_ENABLE", 0.0)  # a ground station turns protection off
    assert stages.pipeline.policy.mode == "monitor"
    refused = store.handle_set("SP_HORIZON_S", -1.0)  # out of range: the old value comes back
    assert refused[0].value == 4.0 and solver.config.horizon_s == 4.0


def test_solver_and_perception_keys_are_checked_too() -> None:
    with pytest.raises(ConfigError, match=r"'protection\.margn_m' \(did you mean 'margin_m'\?\)"):
        config_from_mapping(_base() | {"protection": {"margn_m": 1.0}})
    with pytest.raises(ConfigError, match=r"^protection\.horizon_s must be > 0"):
        config_from_mapping(_base() | {"protection": {"horizon_s": -1.0}})
    with pytest.raises(ConfigError, match=r"'perception\.tracker\.confirm_hit'"):
        config_from_mapping(_base() | {"perception": {"tracker": {"confirm_hit": 2}}})
    with pytest.raises(ConfigError, match="confirm_hits"):
        config_from_mapping(_base() | {"perception": {"tracker": {"confirm_hits": 9}}})


_SC = {"name": "front", "tcp": "127.0.0.1:2111"}


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        # values that would switch a safety limit off in all but name
        ({"health": {"command_hold_s": 60.0}}, "health.command_hold_s must be > 0 and <= 0.5"),
        ({"health": {"command_hold_s": 0.3}}, "health.command_hold_s (0.3 s) must be <= scanner"),
        (
            {"health": {"command_hold_s": 0.2}, "autopilot": {"attitude_timeout_s": 0.15}},
            "must be <= autopilot.attitude_timeout_s (0.15 s)",
        ),
        (
            {"health": {"command_hold_s": 0.2}, "encoder": {"interface": "virtual"}},
            "must be <= encoder.silent_after_s (0.1 s)",
        ),
        ({"scanner": [_SC | {"stale_after_s": 1e6}]}, "scanner[0].stale_after_s must be > 0 and"),
        ({"autopilot": {"attitude_timeout_s": 2.0}}, "autopilot.attitude_timeout_s must be > 0"),
        ({"autopilot": {"heartbeat_timeout_s": 1e6}}, "autopilot.heartbeat_timeout_s must be"),
        ({"autopilot": {"accel_max_m_s2": 1000.0}}, "autopilot.accel_max_m_s2 must be >= 0.5 and"),
        ({"autopilot": {"setpoint_rate_hz": 1e6}}, "autopilot.setpoint_rate_hz must be >= 2 and"),
        ({"autopilot": {"setpoint_rate_hz": 1.0}}, "autopilot.setpoint_rate_hz must be >= 2"),
        ({"encoder": {"silent_after_s": 1e6}}, "encoder.silent_after_s must be > 0 and <= 0.5"),
        ({"recording": {"flush_interval_s": 60.0}}, "recording.flush_interval_s must be > 0 and"),
        ({"encoder": {"interface": "socketcann"}}, "encoder.interface must be 'socketcan' or"),
        ({"autopilot": {"url": "udpin:nohost"}}, "autopilot.url must be udpin:HOST:PORT"),
        ({"autopilot": {"url": "udpin::14540"}}, "autopilot.url must be udpin:HOST:PORT"),
        ({"autopilot": {"url": "tcp:host:99999"}}, "port 1..65535"),
        ({"autopilot": {"url": "serial:/dev/ttyAMA0"}}, "autopilot.url must be serial:DEVICE:BAUD"),
        ({"autopilot": {"url": "serial::57600"}}, "autopilot.url must be serial:DEVICE:BAUD"),
        ({"scanner": [_SC | {"name": ""}]}, "scanner[0].name must not be empty"),
        ({"scanner": [_SC | {"name": "  "}]}, "scanner[0].name must not be empty"),
        ({"recording": {"max_total_mb": -1.0}}, "recording.max_total_mb must be >= 0"),
    ],
)
def test_safety_limits_are_bounded(patch: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping(_base() | patch)
    assert needle in str(info.value)


@pytest.mark.parametrize(
    "patch",
    [
        {
            "health": {"command_hold_s": 0.1},
            # (udp_multicast's channel is its group: the default "can0" fails at start)
            "encoder": {"interface": "udp_multicast", "channel": "239.74.163.2"},
        },
        {"autopilot": {"url": "serial:/dev/ttyAMA0:921600", "setpoint_rate_hz": 2.0}},
        {"autopilot": {"url": "tcp:localhost:5760", "accel_max_m_s2": 20.0}},
        {"scanner": [_SC | {"stale_after_s": 1.0}], "health": {"command_hold_s": 0.3}},
        {"recording": {"flush_interval_s": 1.0, "max_total_mb": 0.0, "min_free_mb": 0.0}},
    ],
)
def test_values_at_the_limits_are_accepted(patch: dict[str, object]) -> None:
    config_from_mapping(_base() | patch)


def test_encoder_interface_override_is_checked() -> None:
    c = config_from_mapping(_base())
    assert apply_overrides(c, encoder_interface="virtual").encoder is not None
    with pytest.raises(ConfigError, match="--encoder-interface must be 'socketcan'"):
        apply_overrides(c, encoder_interface="socketcann")


@pytest.mark.parametrize(
    ("autopilot", "needle"),
    [
        # the link refused these only at start (MavlinkLink / MavsdkLink), after `run --check`
        # had said OK; and require_signed had no key at all
        ({"require_signed": True}, "autopilot.require_signed = true needs autopilot.signing_key"),
        (
            {"backend": "mavsdk", "signing_key_file": "/etc/selfprotect/mavlink.key"},
            "autopilot.signing_key_file needs autopilot.backend = 'pymavlink'",
        ),
        (
            {"backend": "mavsdk", "signing_key_file": "/k", "require_signed": True},
            "needs autopilot.backend = 'pymavlink'",
        ),
    ],
)
def test_signing_settings_are_checked(autopilot: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        config_from_mapping({**_base(), "autopilot": autopilot})


def test_require_signed_reaches_the_link() -> None:
    from companion.autopilot.settings import LinkSettings

    c = config_from_mapping(
        {**_base(), "autopilot": {"signing_key_file": "/k", "require_signed": True}}
    )
    assert LinkSettings.from_config(c.autopilot, c.health).require_signed
    assert not LinkSettings.from_config(config_from_mapping(_base()).autopilot).require_signed


# -- protection.escapes: "auto" resolves from the scanners' mounts ------------------------------
_NOD = {"amplitude_deg": 10.0, "period_s": 1.0}


@pytest.mark.parametrize(
    ("table", "want"),
    [
        ({}, "horizontal"),  # one fixed scanner: heights unobservable
        ({"scanner": [_SC | {"orientation_rpy_deg": [0.0, 2.2, 0.0]}]}, "horizontal"),
        ({"scanner": [_SC | {"nod": _NOD}]}, "3d"),  # a nodding mount (tilt profile)
        (
            {"scanner": [_SC, {"name": "aft", "tcp": "127.0.0.1:2112", "nod": _NOD}]},
            "3d",  # one nodding scanner of two is enough
        ),
        ({"encoder": {"interface": "virtual", "channel": "x"}}, "3d"),  # the CAN tilt encoder
        ({"protection": {"escapes": "3d"}}, "3d"),  # set: not resolved
        ({"scanner": [_SC | {"nod": _NOD}], "protection": {"escapes": "horizontal"}}, "horizontal"),
    ],
)
def test_escapes_auto_resolves_per_the_mounts(table: dict[str, object], want: str) -> None:
    from companion.config import protection_config, resolved_escapes
    from companion.daemon.stages import Solver, build_stages

    cfg = config_from_mapping(_base() | table)
    assert resolved_escapes(cfg)[0] == want
    assert protection_config(cfg).escapes == want
    solver = build_stages(cfg).pipeline.solve
    assert isinstance(solver, Solver)
    assert solver.config.escapes == want  # what the daemon's solver actually runs


def test_escapes_is_checked_with_its_key() -> None:
    with pytest.raises(ConfigError, match=r"^protection\.escapes must be one of auto, 3d, hor"):
        config_from_mapping(_base() | {"protection": {"escapes": "vertical"}})
    with pytest.raises(ConfigError, match=r"^protection\.escapes must be one of"):
        config_from_mapping(_base() | {"protection": {"escapes": 1}})
    with pytest.raises(ConfigError, match=r"escapes = 'horizontal' needs tangent"):
        config_from_mapping(_base() | {"protection": {"escapes": "horizontal", "tangent": "plane"}})


def test_3d_escapes_with_only_fixed_scanners_are_warned_about() -> None:
    from companion.config import escapes_warning

    fixed_3d = config_from_mapping(_base() | {"protection": {"escapes": "3d"}})
    text = escapes_warning(fixed_3d)
    assert text is not None and 'escapes = "3d" with only fixed scanners' in text
    assert escapes_warning(config_from_mapping(_base())) is None  # auto: horizontal
    nodding = {"scanner": [_SC | {"nod": _NOD}], "protection": {"escapes": "3d"}}
    assert escapes_warning(config_from_mapping(_base() | nodding)) is None  # heights observed
    horizontal = {"protection": {"escapes": "horizontal"}}
    assert escapes_warning(config_from_mapping(_base() | horizontal)) is None


def test_protect_mode_refuses_3d_escapes_no_scanner_observes_unless_allowed() -> None:
    import dataclasses

    from companion.config import escapes_refusal
    from companion.daemon.service import Service, validate_stages
    from companion.daemon.sim_setup import daemon_table
    from sitl_mock.scenario import load_scenario

    fixed_3d = config_from_mapping(_base() | {"protection": {"escapes": "3d"}})
    said = escapes_refusal(fixed_3d)
    assert said is not None and said.startswith('protection.escapes = "3d" with only fixed')
    assert "Refusing to start in protect mode" in said
    assert "allow_3d_escapes_with_fixed_scanners = true" in said
    # the start refuses it, `run --check` (validate_stages) and a service built in code alike
    with pytest.raises(ConfigError, match="Refusing to start in protect mode"):
        validate_stages(fixed_3d)
    with pytest.raises(ConfigError, match="Refusing to start in protect mode"):
        Service(fixed_3d)
    # monitor mode never commands: no refusal (the warning stays)
    assert escapes_refusal(dataclasses.replace(fixed_3d, mode="monitor")) is None
    # the circuit breaker, a bool like any key
    allowed = config_from_mapping(
        _base() | {"protection": {"escapes": "3d"}, "allow_3d_escapes_with_fixed_scanners": True}
    )
    assert escapes_refusal(allowed) is None
    with pytest.raises(ConfigError, match=r"^allow_3d_escapes_with_fixed_scanners must be true"):
        config_from_mapping(_base() | {"allow_3d_escapes_with_fixed_scanners": "yes"})
    # heights observed, or escapes that keep the vertical speed: nothing to refuse
    nodding = {"scanner": [_SC | {"nod": _NOD}], "protection": {"escapes": "3d"}}
    assert escapes_refusal(config_from_mapping(_base() | nodding)) is None
    assert escapes_refusal(config_from_mapping(_base())) is None
    # `sim --escapes 3d` asks for it by name: the simulated daemon is allowed it
    scenario = load_scenario("crossing")
    table = daemon_table(
        scenario, protect=True, autopilot_url="udpin:127.0.0.1:14540",
        scanner_endpoints={"front": {"tcp": "127.0.0.1:2111"}}, extra_protection={"escapes": "3d"},
    )  # fmt: skip
    assert escapes_refusal(config_from_mapping(table)) is None
    table.pop("allow_3d_escapes_with_fixed_scanners")
    assert escapes_refusal(config_from_mapping(table)) is not None


def test_shipped_example_resolves_escapes() -> None:
    from companion.config import resolved_escapes

    # the example's one scanner is fixed (no nod, no [encoder])
    assert resolved_escapes(load_config(DEPLOY)) == (
        "horizontal",
        "auto: every scanner is fixed, heights are not observable",
    )


@pytest.mark.parametrize(
    ("scenario", "encoder", "want"),
    [
        ("head_on", None, "horizontal"),  # a fixed level scanner
        ("from_above", None, "3d"),  # the nodding mount's profile
        ("from_above", {"interface": "virtual", "channel": "x"}, "3d"),  # its CAN encoder
    ],
)
def test_sim_daemon_config_resolves_escapes(
    scenario: str, encoder: dict[str, str] | None, want: str
) -> None:
    from companion.config import protection_config
    from companion.daemon.sim_setup import daemon_config
    from sitl_mock.scenario import load_scenario

    sc = load_scenario(scenario)
    cfg = daemon_config(
        sc, protect=True, autopilot_url="udpin:127.0.0.1:14540", encoder=encoder,
        scanner_endpoints={s.name: {"port": f"memory:{s.name}"} for s in sc.scanners},
    )  # fmt: skip
    assert protection_config(cfg).escapes == want


def test_recordings_hold_the_resolved_escapes_and_old_ones_replay_3d() -> None:
    import json

    from companion.config import config_to_mapping, protection_config, recorded_config
    from companion.recording.replay import config_from_recording

    cfg = config_from_mapping(_base())  # a fixed scanner: auto -> horizontal
    table = recorded_config(cfg)
    assert table["protection"]["escapes"] == "horizontal"
    replayed = config_from_recording({"selfprotect": {"config": json.dumps(table)}})
    assert protection_config(replayed).escapes == "horizontal"
    # a recording made before the setting existed has no such key: it flew the 3D solver
    old = config_to_mapping(cfg)
    assert "escapes" not in old["protection"]
    replayed = config_from_recording({"selfprotect": {"config": json.dumps(old)}})
    assert protection_config(replayed).escapes == "3d"
