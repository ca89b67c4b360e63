"""Configuration values a review found passing validation and then failing (a traceback, an
exit 1 at start that systemd restarts forever) or silently switching protection off: each is now
a ConfigError naming the key (and the file)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import config_from_mapping, load_config
from companion.errors import ConfigError

_SC = {"name": "front", "tcp": "127.0.0.1:2111"}


def _base(**top: object) -> dict[str, object]:
    return {"mode": "protect", "scanner": [dict(_SC)], **top}


def _refused(table: dict[str, object], needle: str) -> str:
    with pytest.raises(ConfigError) as info:
        config_from_mapping(table)
    assert needle in str(info.value), str(info.value)
    return str(info.value)


# -- A: files, integers, digits -----------------------------------------------------------------
def test_a_config_file_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe")
    with pytest.raises(ConfigError, match=r"bin\.toml is not UTF-8 text"):
        load_config(binary)


def test_a_scenario_or_solver_file_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    from companion.protection.config import ProtectionConfig
    from sitl_mock.scenario import load_scenario

    binary = tmp_path / "bin.toml"
    binary.write_bytes(b'name = "x"\n\xff\xfe')
    with pytest.raises(ConfigError, match=r"scenario file .*bin\.toml is not UTF-8 text"):
        load_scenario(binary)
    with pytest.raises(ConfigError, match=r"solver config .*bin\.toml is not UTF-8 text"):
        ProtectionConfig.from_toml_file(binary)


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        (
            {"perception": {"tracker": {"confirm_window": 99999999999999999999}}},
            "perception.tracker.confirm_window must be a 64-bit integer",
        ),
        ({"recording": {"keep_files": 2**64}}, "recording.keep_files must be a 64-bit integer"),
        ({"encoder": {"zero_offset_counts": 2**40}}, "encoder.zero_offset_counts must be >="),
    ],
)
def test_integers_are_bounded(table: dict[str, object], needle: str) -> None:
    _refused(_base(**table), needle)


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"scanner": [_SC | {"tcp": "h:²"}]}, "scanner[0].tcp must be HOST:PORT"),
        ({"scanner": [_SC | {"tcp": "h:١٢"}]}, "scanner[0].tcp must be HOST:PORT"),
        ({"autopilot": {"url": "udpin:h:²"}}, "autopilot.url must be udpin:HOST:PORT"),
        ({"autopilot": {"url": "serial:/dev/ttyAMA0:²"}}, "autopilot.url must be serial:"),
    ],
)
def test_ports_take_ascii_digits_only(patch: dict[str, object], needle: str) -> None:
    _refused(_base() | patch, needle)


# -- B: safety ----------------------------------------------------------------------------------
def test_more_confirmations_than_the_tracker_remembers_are_refused() -> None:
    from companion.config import _RANGES
    from companion.perception.track_rows import _OPP_MAX
    from companion.perception.tracker import TrackerConfig

    # 33 hits of 40 passed, and the tracker remembers 32 scans: nothing ever confirmed
    tracker = {"confirm_hits": 33, "confirm_window": 40}
    _refused(
        _base(perception={"tracker": tracker}),
        "perception.tracker.confirm_hits must be >= 1 and <= 32 (the tracker remembers",
    )
    tracker = {"confirm_hits": 20, "confirm_window": 33}
    _refused(_base(perception={"tracker": tracker}), "perception.tracker.confirm_window must be")
    config_from_mapping(_base(perception={"tracker": {"confirm_hits": 32, "confirm_window": 32}}))
    # the file's bound is the tracker's memory; code cannot build the dead tracker either
    assert _RANGES[("TrackerConfig", "confirm_hits")].hi == _OPP_MAX == 32
    assert _RANGES[("TrackerConfig", "confirm_window")].hi == _OPP_MAX
    with pytest.raises(ConfigError, match=r"tracker\.confirm_hits must be in 1\.\.32"):
        TrackerConfig(confirm_hits=33, confirm_window=40)


_PERCEPTION_BAD = [
    ({"pose_timeout_s": 0}, "perception.pose_timeout_s must be > 0"),
    ({"pose_timeout_s": -1}, "perception.pose_timeout_s must be > 0"),
    ({"pose_timeout_s": 1e9}, "perception.pose_timeout_s must be > 0 and <= 1"),
    ({"scan_timeout_s": 1e9}, "perception.scan_timeout_s must be > 0 and <= 2"),
    ({"max_pose_extrapolation_s": -1}, "perception.max_pose_extrapolation_s must be >= 0"),
    ({"max_pose_extrapolation_s": 1e9}, "perception.max_pose_extrapolation_s must be >= 0"),
    ({"segmentation": {"min_points": 10**6}}, "perception.segmentation.min_points must be >= 1"),
    ({"segmentation": {"range_sigma_m": -1}}, "perception.segmentation.range_sigma_m must be > 0"),
    ({"segmentation": {"range_sigma_m": 0}}, "perception.segmentation.range_sigma_m must be > 0"),
    ({"segmentation": {"gap_beams": -1}}, "perception.segmentation.gap_beams must be >= 0"),
    ({"timing": {"mirror_period_s": 0}}, "perception.timing.mirror_period_s must be > 0"),
    ({"timing": {"mirror_period_s": -1}}, "perception.timing.mirror_period_s must be > 0"),
    ({"timing": {"baud": 10**20}}, "perception.timing.baud must be"),
    ({"timing": {"baud": 1200}}, "perception.timing.baud must be >= 9600"),
    ({"tracker": {"stale_after_s": 1e9}}, "perception.tracker.stale_after_s must be > 0 and"),
    ({"tracker": {"delete_after_s": 1e9}}, "perception.tracker.delete_after_s must be > 0 and"),
    ({"tracker": {"init_velocity_sigma_m_s": 0}}, "tracker.init_velocity_sigma_m_s must be > 0"),
    ({"tracker": {"radius_window_s": -1}}, "perception.tracker.radius_window_s must be > 0"),
    ({"tracker": {"height_window_s": 0}}, "perception.tracker.height_window_s must be > 0"),
    ({"tracker": {"confident_position_sigma_m": -1}}, "confident_position_sigma_m must be > 0"),
    ({"tracker": {"spawn_separation_m": -1}}, "perception.tracker.spawn_separation_m must be >="),
    ({"tracker": {"tentative_delete_after_s": 0}}, "tracker.tentative_delete_after_s must be > 0"),
]


@pytest.mark.parametrize(("perception", "needle"), _PERCEPTION_BAD)
def test_perception_keys_are_bounded(perception: dict[str, object], needle: str) -> None:
    _refused(_base(perception=perception), needle)


def test_perception_values_in_use_are_accepted() -> None:
    # what the shipped configuration and the tests' flights use stays valid
    config_from_mapping(
        _base(
            perception={
                "scan_timeout_s": 0.5,
                "pose_timeout_s": 0.3,
                "max_pose_extrapolation_s": 0.0,
                "timing": {"baud": 500000, "mirror_period_s": 1 / 75},
                "segmentation": {"min_points": 10, "range_sigma_m": 0.01},
                "tracker": {"delete_after_s": 2.0, "height_window_s": 3.0, "max_range_m": 80.0},
            }
        )
    )


def test_a_command_bound_too_small_to_turn_is_refused() -> None:
    _refused(
        _base(autopilot={"accel_max_m_s2": 1e-12}),
        "autopilot.accel_max_m_s2 must be >= 0.5 and <= 20 (below 0.5 m/s^2 no escape",
    )
    config_from_mapping(_base(autopilot={"accel_max_m_s2": 0.5}))


@pytest.mark.parametrize(
    ("scanner", "needle"),
    [
        ({"port": "/dev/lms291", "target_baud": 9600}, "every 0.76 s at best"),
        ({"port": "/dev/lms291", "target_baud": 19200}, "every 0.38 s at best"),
        ({"tcp": "h:1", "tcp_baud_policy": "send", "target_baud": 9600}, "0.76 s"),
        ({"tcp": "h:1", "baud": 9600}, 'a faster rate with tcp_baud_policy = "send"'),
    ],
)
def test_a_line_rate_that_makes_every_scan_stale_is_refused(
    scanner: dict[str, object], needle: str
) -> None:
    msg = _refused({"scanner": [{"name": "front", **scanner}]}, needle)
    assert "scanner[0].stale_after_s (0.25 s)" in msg


def test_line_rates_that_keep_up_are_accepted() -> None:
    for scanner in (
        {"port": "/dev/lms291", "target_baud": 38400},  # 0.19 s
        {"port": "/dev/lms291", "target_baud": 9600, "stale_after_s": 1.0},  # knowingly slow
        {"tcp": "h:1"},  # the rate is the sensor's (checked at connect)
        {"tcp": "h:1", "baud": 500000},
        {"tcp": "h:1", "baud": 9600, "tcp_baud_policy": "send"},  # switched to 500000
    ):
        config_from_mapping({"scanner": [{"name": "front", **scanner}]})


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"protection": {"robot_radius_m": 1e300}}, "robot_radius_m must be >= 0 and <= 50"),
        ({"protection": {"margin_m": 1e160}}, "protection.margin_m must be >= 0 and <= 20"),
        ({"protection": {"floor_m": 1e300}}, "protection.floor_m must be >= 0 and <= 1000"),
        ({"protection": {"ceiling_m": 1e300}}, "protection.ceiling_m must be > 0 and <= 10000"),
        ({"protection": {"accel_max_m_s2": 1e-300}}, "protection.accel_max_m_s2 must be >= 0.5"),
        ({"protection": {"horizon_s": 1e9}}, "protection.horizon_s must be > 0 and <= 60"),
        ({"protection": {"time_constant_s": 1e9}}, "protection.time_constant_s must be >="),
        ({"protection": {"speed_max_m_s": 1e9}}, "protection.speed_max_m_s must be > 0 and"),
        ({"health": {"clear_hold_s": 1e9}}, "health.clear_hold_s must be >= 0 and <= 60"),
        (
            {"scanner": [_SC | {"nod": {"amplitude_deg": 10, "period_s": 1e-9}}]},
            "scanner[0].nod.period_s must be >= 0.2 and <= 60",
        ),
    ],
)
def test_sizes_holds_and_periods_are_bounded(patch: dict[str, object], needle: str) -> None:
    _refused(_base() | patch, needle)


# -- C, D: what the start refused after --check passed ------------------------------------------
def test_an_encoder_counting_the_other_way_is_accepted() -> None:
    c = config_from_mapping(_base(encoder={"interface": "virtual", "scale_deg_per_count": -0.02}))
    assert c.encoder is not None and c.encoder.scale_deg_per_count == -0.02
    _refused(_base(encoder={"scale_deg_per_count": 0.0}), "encoder.scale_deg_per_count must be")


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"encoder": {"port": 70000}}, "encoder.port must be >= 1 and <= 65535"),
        ({"encoder": {"port": -1}}, "encoder.port must be >= 1 and <= 65535"),
        (
            {"encoder": {"interface": "udp_multicast", "channel": "not-an-addr"}},
            "encoder.channel must be a multicast group address",
        ),
        (
            {"encoder": {"interface": "udp_multicast", "channel": "10.0.0.1"}},
            "encoder.channel must be a multicast group address",
        ),
        ({"autopilot": {"url": "udpin:host name:14540"}}, "autopilot.url must be udpin:HOST:PORT"),
        ({"autopilot": {"url": "udpin: :14540"}}, "autopilot.url must be udpin:HOST:PORT"),
        ({"autopilot": {"url": "tcp:\t:5760"}}, "autopilot.url must be tcp:HOST:PORT"),
        ({"autopilot": {"url": "memory:"}}, "autopilot.url must start with udpin:"),
        ({"autopilot": {"url": "memory:x:0"}}, "autopilot.url must start with udpin:"),
    ],
)
def test_what_the_start_would_refuse_is_refused_by_check(
    patch: dict[str, object], needle: str
) -> None:
    _refused(_base() | patch, needle)


def test_multicast_groups_are_accepted() -> None:
    for group in ("239.74.163.2", "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"):
        enc = {"interface": "udp_multicast", "channel": group, "port": 43113}
        config_from_mapping(_base(encoder=enc))


@pytest.mark.parametrize(
    ("scanners", "needle"),
    [
        ([{"port": ""}], "scanner[0].port must name a serial device"),
        ([{"port": "  "}], "scanner[0].port must name a serial device"),
        ([{"port": "/tmp"}], "scanner[0].port '/tmp' is a directory"),
        ([{"tcp": " :2111"}], "scanner[0].tcp must be HOST:PORT"),
        ([{"tcp": "a b:2111"}], "scanner[0].tcp must be HOST:PORT"),
        (
            [{"name": "a", "port": "/dev/lms291"}, {"name": "b", "port": "/dev/lms291"}],
            "scanner[1] is reached at /dev/lms291, as scanner[0] is",
        ),
        (
            [{"name": "a", "tcp": "Conv:4001"}, {"name": "b", "tcp": "conv:04001"}],
            "scanner[1] is reached at tcp:conv:04001, as scanner[0] is",
        ),
    ],
)
def test_scanner_endpoints_are_checked(scanners: list[dict[str, object]], needle: str) -> None:
    named = [{"name": "front"} | sc for sc in scanners]
    _refused({"scanner": named}, needle)


def test_two_scanners_on_their_own_endpoints_are_accepted() -> None:
    config_from_mapping(
        {
            "scanner": [
                {"name": "a", "port": "/dev/lms291"},
                {"name": "b", "port": "/dev/lms291b"},
                {"name": "c", "tcp": "conv:4001"},
                {"name": "d", "tcp": "conv:4002"},
            ]
        }
    )


# -- E: messages --------------------------------------------------------------------------------
def test_a_nod_error_names_the_scanner_and_the_file(tmp_path: Path) -> None:
    _refused(
        _base(scanner=[_SC, {"name": "tilt", "tcp": "h:2", "nod": {"amplitude_deg": 200}}]),
        "scanner[1].nod: |amplitude_deg| + |center_deg| must stay below 90",
    )
    f = tmp_path / "nod.toml"
    f.write_text('[[scanner]]\ntcp = "h:1"\nnod = { amplitude_deg = 200 }\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"nod\.toml: scanner\[0\]\.nod: \|amplitude_deg\|"):
        load_config(f)
