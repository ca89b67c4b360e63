"""The command-line forms: run --check, sim --fast --json, replay of a .tlog."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap_edit import copy_recording

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(180)


def _cli(*args: str, timeout: float = 150) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli.main", *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT,
    )  # fmt: skip


def test_a_start_stopped_by_its_configuration_is_status_78_not_restarted(tmp_path: Path) -> None:
    """EX_CONFIG: the unit's RestartPreventExitStatus keeps systemd from restarting a start the
    same file will stop again; other errors keep status 1 (another command's, here)."""
    from companion.errors import EX_CONFIG

    unit = (ROOT / "deploy" / "selfprotect.service").read_text()
    assert f"\nRestartPreventExitStatus={EX_CONFIG}\n" in unit and "\nRestart=on-failure\n" in unit
    bad = tmp_path / "bad.toml"
    bad.write_text('mode = "protect"\nlog_level = "loud"\n[[scanner]]\ntcp = "127.0.0.1:1"\n')
    for args in (["run", "--config", str(bad)], ["run", "--config", str(bad), "--check"]):
        out = _cli(*args)
        assert out.returncode == EX_CONFIG, (args, out.stderr)
        assert "selfprotect run: error:" in out.stderr and "log_level" in out.stderr
    other = _cli("replay", str(tmp_path / "nope.mcap"))
    assert other.returncode == 1, other.stderr


def test_run_check_validates_and_names_the_key(tmp_path: Path) -> None:
    ok = _cli("run", "--config", str(ROOT / "deploy" / "selfprotect.toml"), "--check")
    assert ok.returncode == 0, ok.stderr
    assert "configuration OK: mode monitor" in ok.stdout
    # the example's scanner is fixed: escapes "auto" resolves to horizontal, and says why
    assert "escapes horizontal (auto: every scanner is fixed" in ok.stdout
    assert "escapes" not in ok.stderr
    # 3D escapes with the example's fixed scanner: still valid, and a warning says why not
    example = (ROOT / "deploy" / "selfprotect.toml").read_text(encoding="utf-8")
    assert '# escapes = "auto"' in example
    three_d = tmp_path / "three_d.toml"
    three_d.write_text(example.replace('# escapes = "auto"', 'escapes = "3d"', 1))
    warned = _cli("run", "--config", str(three_d), "--check")
    assert warned.returncode == 0, warned.stderr
    assert "escapes 3d (set)" in warned.stdout
    assert 'warning: protection.escapes = "3d" with only fixed scanners' in warned.stderr
    # ... in monitor mode; in protect mode the start refuses it, unless allowed by name
    protect_3d = tmp_path / "protect_3d.toml"
    protect_3d.write_text(three_d.read_text().replace('mode = "monitor"', 'mode = "protect"', 1))
    refused = _cli("run", "--config", str(protect_3d), "--check")
    assert refused.returncode == 78, refused.stdout
    assert "Refusing to start in protect mode" in refused.stderr
    assert "configuration OK" not in refused.stdout
    allowed = tmp_path / "allowed.toml"
    breaker = "allow_3d_escapes_with_fixed_scanners = "
    assert f"\n{breaker}false\n" in example
    allowed.write_text(protect_3d.read_text().replace(f"{breaker}false", f"{breaker}true", 1))
    flown = _cli("run", "--config", str(allowed), "--check")
    assert flown.returncode == 0, flown.stderr
    assert "configuration OK: mode protect" in flown.stdout
    assert 'warning: protection.escapes = "3d" with only fixed scanners' in flown.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('mode = "protect"\n[[scanner]]\ntcp = "127.0.0.1:1"\nbaud = 9601\n')
    out = _cli("run", "--config", str(bad), "--check")
    assert out.returncode == 78
    assert "scanner[0].baud must be one of" in out.stderr
    over = _cli("run", "--config", str(ROOT / "deploy" / "selfprotect.toml"), "--check",
                "--mode", "protect", "--scanner-tcp", "10.0.0.7:4001")  # fmt: skip
    assert (
        over.returncode == 0
        and "mode protect" in over.stdout
        and "tcp:10.0.0.7:4001" in over.stdout
    )


def test_run_check_refuses_unsafe_limits_and_bad_overrides(tmp_path: Path) -> None:
    deploy = str(ROOT / "deploy" / "selfprotect.toml")
    bad = tmp_path / "lax.toml"
    bad.write_text(
        'mode = "protect"\n[[scanner]]\ntcp = "127.0.0.1:1"\n[health]\ncommand_hold_s = 60.0\n'
    )
    out = _cli("run", "--config", str(bad), "--check")
    assert out.returncode == 78 and "health.command_hold_s must be > 0 and <= 0.5" in out.stderr
    out = _cli("run", "--config", deploy, "--check", "--autopilot-url", "udpin:nohost")
    assert out.returncode == 78 and "autopilot.url must be udpin:HOST:PORT" in out.stderr
    out = _cli("run", "--config", deploy, "--check", "--encoder-interface", "socketcann")
    assert out.returncode == 2 and "--encoder-interface" in out.stderr


def test_sim_fast_json_summary() -> None:
    out = _cli("sim", "head_on", "--fast", "--json", "--compare")
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    on, off = doc["protected"], doc["unprotected"]
    for key in ("collision", "min_separation_m", "activations", "first_activation_s",
                "max_accel_m_s2"):  # fmt: skip
        assert key in on and key in off
    assert off["collision"] and not on["collision"]
    assert on["activations"] >= 1 and on["fast"]
    assert on["sim_s"] / on["wall_s"] > 1.0


def test_replay_reads_a_tlog(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = 1_700_000_000_000_000
    blob = b""
    for k, custom in enumerate(
        (4 << 16 | 4 << 24, 4 << 16 | 4 << 24, 6 << 16)
    ):  # mission, offboard
        hb = common.MAVLink_heartbeat_message(2, 12, 129, custom, 4, 3).pack(mav)
        blob += struct.pack(">Q", t0 + k * 1_000_000) + hb
    st = common.MAVLink_statustext_message(4, b"SP avoiding", 0, 0).pack(mav)
    blob += struct.pack(">Q", t0 + 3_000_000) + st
    path = tmp_path / "flight.tlog"
    path.write_bytes(blob)
    out = _cli("replay", str(path), "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["packets"] == 4
    assert [m for _, m in doc["modes"]] == ["AUTO.MISSION", "OFFBOARD"]
    assert doc["status_texts"][0][1] == "SP avoiding"


def test_replay_help_lists_every_exit_status() -> None:
    from companion.cli import replay_cmd

    out = _cli("replay", "--help")
    assert out.returncode == 0 and "exit status:" in out.stdout
    listed = {int(line.split()[0]) for line in out.stdout.split("exit status:")[1].splitlines()
              if line.strip() and line.split()[0].isdigit()}  # fmt: skip
    codes = {getattr(replay_cmd, n) for n in dir(replay_cmd) if n.startswith("EXIT_")}
    assert codes <= listed and {1, 2, 141} <= listed, out.stdout


def test_replay_of_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    out = _cli("replay", str(tmp_path / "nope.mcap"))
    assert out.returncode == 1
    assert "cannot open recording" in out.stderr
    # said before the replay's machinery (its kernels) loads; so is a config that is not there
    code = (
        "import sys; from companion.cli.main import main; rc = main(sys.argv[1:]); "
        "print('LOADED' if 'companion.recording.replay' in sys.modules else 'NOT LOADED', rc)"
    )
    for args, said in (
        ([str(tmp_path / "nope.mcap")], f"cannot open recording {tmp_path / 'nope.mcap'}: No such"),
        ([str(tmp_path)], f"cannot open recording {tmp_path}: Is a directory"),
    ):
        early = subprocess.run(
            [sys.executable, "-c", code, "replay", *args],
            capture_output=True, text=True, timeout=60, cwd=ROOT,
        )  # fmt: skip
        assert said in early.stderr, early.stderr
        assert early.stdout.split() == ["NOT", "LOADED", "1"], early.stdout
    rec = tmp_path / "any.mcap"
    rec.write_bytes(b"")
    no_config = subprocess.run(
        [sys.executable, "-c", code, "replay", str(rec), "--config", str(tmp_path / "c.toml")],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert f"cannot read config file {tmp_path / 'c.toml'}" in no_config.stderr
    assert no_config.stdout.split() == ["NOT", "LOADED", "1"], no_config.stdout


def test_run_check_reports_what_the_start_would_meet(tmp_path: Path) -> None:
    # A bench bring-up: each of these passed `run --check` silently ("configuration OK").
    text = (ROOT / "deploy" / "selfprotect.toml").read_text()
    missing_port = tmp_path / "port.toml"
    missing_port.write_text(text.replace('"/dev/lms291"', f'"{tmp_path / "ttyUSB9"}"'))
    out = _cli("run", "--config", str(missing_port), "--check")
    # a warning, not an error: install.sh checks before the adapter is there; the service waits
    assert out.returncode == 0, out.stderr
    assert f"warning: scanner[0].port: {tmp_path / 'ttyUSB9'} does not exist" in out.stderr
    udp = tmp_path / "udp.toml"
    udp.write_text(text.replace('"udpin:127.0.0.1:14540"', '"udp:10.0.0.2:14550"'))
    out = _cli("run", "--config", str(udp), "--check")
    assert out.returncode == 0 and "(listens on UDP 10.0.0.2:14550)" in out.stdout
    key = tmp_path / "key.toml"
    key.write_text(
        text.replace("# signing_key_file = ", f'signing_key_file = "{tmp_path / "no.key"}" # ')
    )
    out = _cli("run", "--config", str(key), "--check")
    assert out.returncode == 78
    assert "autopilot.signing_key_file: cannot read signing key file" in out.stderr
    out = _cli("run", "--check")
    assert out.returncode == 78 and "give --config FILE" in out.stderr


def test_a_closed_pipe_is_not_a_traceback(tmp_path: Path) -> None:
    # `selfprotect replay run.mcap | head` ended in a BrokenPipeError traceback.
    import os

    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = common.MAVLink_heartbeat_message(2, 12, 129, 4 << 16 | 4 << 24, 4, 3).pack(mav)
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + k) + hb for k in range(3)))
    # unbuffered: the write itself fails; buffered: the flush at the end does
    for unbuffered in ("1", ""):
        read_end, write_end = os.pipe()
        os.close(read_end)  # the reader has gone before anything is written
        env = {**os.environ, "PYTHONUNBUFFERED": unbuffered}
        try:
            out = subprocess.run(
                [sys.executable, "-m", "companion.cli.main", "replay", str(path), "--json"],
                stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=60, cwd=ROOT,
                env=env, check=False,
            )  # fmt: skip
        finally:
            os.close(write_end)
        assert "Traceback" not in out.stderr and "BrokenPipe" not in out.stderr, out.stderr
        assert out.returncode == 141, (unbuffered, out.returncode, out.stderr)


# -- bad input: a clear error, a non-zero exit, no traceback (a user's review) --------
@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A kept 3-second fast flight (its recording), for the replay forms below."""
    work = tmp_path_factory.mktemp("short")
    out = _cli("sim", "--fast", "--json", "--duration", "3", "--workdir", str(work))
    assert out.returncode == 0, out.stderr[-2000:]
    rec = Path(json.loads(out.stdout)["recording"])
    assert rec.is_file()  # --workdir keeps it, and the summary says where
    return rec


def test_sim_without_workdir_names_no_recording_it_deleted() -> None:
    out = _cli("sim", "--fast", "--json", "--duration", "1")
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["recording"] is None


@pytest.mark.parametrize("value", ["nan", "inf", "0"])
def test_sim_refuses_a_duration_that_is_not_a_positive_number(value: str) -> None:
    out = _cli("sim", "--fast", "--duration", value, timeout=30)  # inf flew forever before
    assert out.returncode == 1 and "--duration must be a number of seconds > 0" in out.stderr
    assert "Traceback" not in out.stderr


def test_sim_reports_a_bad_scenario_before_the_kernels_load(tmp_path: Path) -> None:
    """On a fresh clone the kernels take a minute to compile: a typo must not wait for it."""
    bad = tmp_path / "typo.toml"
    bad.write_text('name = "x"\nduration_s = "ten"\n')
    code = (
        "import sys; from companion.cli.main import main; rc = main(sys.argv[1:]); "
        "print('LOADED' if 'companion.daemon.service' in sys.modules else 'NOT LOADED')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, "sim", "--fast", str(bad)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert f"scenario file {bad}: duration_s must be a finite number" in out.stderr
    assert out.stdout.strip() == "NOT LOADED"
    folder = _cli("sim", str(tmp_path), "--fast", timeout=60)
    assert folder.returncode == 1 and "is a directory" in folder.stderr


def test_sim_says_3d_escapes_with_fixed_scanners_are_unsafe(tmp_path: Path) -> None:
    """The daemon's own warning goes to its log (unseen without -v): sim says it itself."""
    nodding = tmp_path / "nodding.toml"
    nodding.write_text(
        'name = "nodding"\nduration_s = 0.3\n[[scanner]]\n'
        "nod = { amplitude_deg = 10.0, period_s = 1.0 }\n"
    )
    said = "warning: --escapes 3d with only fixed scanners"
    for args, warned in (
        (["head_on", "--escapes", "3d"], True),
        (["head_on"], False),
        (["head_on", "--escapes", "horizontal"], False),
        ([str(nodding), "--escapes", "3d"], False),  # a nodding scanner sees heights
    ):
        out = _cli("sim", *args, "--fast", "--no-progress", "--json", "--duration", "0.3")
        assert out.returncode == 0, out.stderr
        assert (said in out.stderr) is warned, (args, out.stderr)


def test_suite_says_what_failed_and_keeps_the_names_whole(tmp_path: Path) -> None:
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "a_rather_long_scenario_name.toml").write_text(
        'name = "x"\n[[obstacle]]\nshape = "sphere"\nradius_m = -2\nstart_ned_m = [9, 0, -10]\n'
    )
    out = _cli("sim", "--suite", str(suite), "--fast", "--no-progress")
    assert out.returncode == 1
    assert "obstacle[0].radius_m must be > 0, got -2" in out.stderr  # not just "error"
    assert "a_rather_long_scenario_name" in out.stdout  # not "a_rat…" in a pipe's 80 columns
    none = _cli("sim", "--suite", str(suite / "a_rather_long_scenario_name.toml"), "--fast")
    assert none.returncode == 1 and "not a directory" in none.stderr


def test_replay_refuses_what_is_not_a_tlog_and_another_flights_tlog(
    tmp_path: Path, short_run: Path
) -> None:
    from pymavlink.dialects.v20 import common

    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(bytes((i * 131 + 7) % 256 for i in range(5000)))
    for args in (
        ("replay", str(garbage)),
        ("replay", str(short_run), "--quiet", "--tlog", str(garbage)),
    ):
        out = _cli(*args, timeout=60)  # with --tlog: it never ended before
        assert out.returncode == 1 and "holds no MAVLink packet" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = common.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3).pack(mav)
    old = tmp_path / "2020.tlog"  # a flight of 2020: nowhere near the recording
    old.write_bytes(b"".join(struct.pack(">Q", 1_600_000_000_000_000 + k * 10**6) + hb
                             for k in range(3)))  # fmt: skip
    out = _cli("replay", str(short_run), "--quiet", "--tlog", str(old), timeout=60)
    assert out.returncode == 1 and "does not overlap the recording" in out.stderr, out.stderr
    assert "2020-09-13" in out.stderr


def test_replay_names_the_fields_that_differ_and_another_version(
    tmp_path: Path, short_run: Path
) -> None:
    """A recorded decision dropped (as an edited copy would): the next ones differ in their
    seq (the same scans, numbered one lower), and the line says so; a file another version
    wrote is named in the summary."""
    edited = copy_recording(
        short_run, tmp_path / "edited.mcap",
        keep=lambda topic, i: not (topic == "/decisions" and i == 19),  # the 20th decision
        metadata=lambda name, md: {**md, "version": "9.9.9"},
    )  # fmt: skip
    out = _cli("replay", str(edited), timeout=60)
    assert out.returncode == 3, out.stderr
    lines = out.stdout.splitlines()
    assert lines[18].endswith("=") and lines[19].endswith("DIFFERS (seq)"), lines[17:21]
    assert "(recorded by selfprotect 9.9.9, replayed by " in lines[-1]
    js = _cli("replay", str(edited), "--json", timeout=60)
    docs = [json.loads(line) for line in js.stdout.splitlines()]
    assert docs[19]["reproduced"] is False and docs[19]["differs"] == ["seq"]
    assert "differs" not in docs[18]
    assert docs[-1]["summary"]["recorded_version"] == "9.9.9"


def test_replay_bad_options_and_a_closed_pipe(tmp_path: Path, short_run: Path) -> None:
    out = _cli("replay", str(short_run), "--speed", "nan", timeout=60)
    assert out.returncode == 1 and "--speed must be a number > 0" in out.stderr
    out = _cli("replay", str(short_run), "--quiet", "--plot", str(tmp_path / "no" / "x.png"))
    assert out.returncode == 1 and "cannot write the plot" in out.stderr
    assert "Traceback" not in out.stderr
    # `| head -1`: the reader leaves after one line; the writer ends quietly (141, as SIGPIPE)
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli.main", "replay", str(short_run), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    assert json.loads(proc.stdout.readline())["seq"] == 1
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(60) == 141 and "Traceback" not in err and "BrokenPipe" not in err


def test_mock_scanner_summary_lists_the_fault_counts_not_a_repr() -> None:
    from companion.cli.mock_scanner_cmd import _counts
    from sitl_mock.lms291.faults import FaultCounters

    text = _counts(FaultCounters(crc_corrupted=2))
    assert text == (
        "crc_corrupted=2, bytes_dropped=0, naks_injected=0, disconnects=0, scans_flagged=0"
    )


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("--suite", "sitl_mock/scenarios", "--plot", "x.png"), "--plot cannot go with it"),
        (("--suite", "sitl_mock/scenarios", "--no-protect"), "--no-protect cannot go with it"),
        (("crossing", "--suite", "sitl_mock/scenarios"), "a scenario cannot go with it"),
        (("--jobs", "4"), "give --suite DIR too"),
    ],
)
def test_sim_refuses_options_that_would_be_ignored(args: tuple[str, ...], says: str) -> None:
    # a user review found --suite ignoring --plot, --no-protect and a scenario without a word,
    # and --jobs doing nothing without --suite
    out = _cli("sim", "--fast", *args, timeout=60)
    assert out.returncode == 1 and says in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
