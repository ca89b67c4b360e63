"""`selfprotect solve`: JSON lines in, one decision (or one error naming the problem) per line."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from companion.cli import solve_cmd
from companion.cli.main import main
from companion.protection.config import ProtectionConfig

BASE = ProtectionConfig.from_mapping(solve_cmd.CLI_DEFAULTS)
GOOD = {"p_rel_m": [30, 1, 0], "v_robot_m_s": [6, 0, 0], "v_obstacle_m_s": [-4, 0, 0],
        "radius_m": 3}  # fmt: skip


def _run(lines: list[str], base: ProtectionConfig = BASE) -> tuple[int, list[dict[str, object]]]:
    out = io.StringIO()
    bad = solve_cmd.solve_stream(lines, out, base)
    return bad, [json.loads(x) for x in out.getvalue().splitlines()]


def test_one_encounter_has_every_key() -> None:
    bad, res = _run([json.dumps(GOOD)])
    assert bad == 0 and len(res) == 1
    r = res[0]
    for key in ("threat", "t_cpa_s", "d_cpa_m", "feasible", "v_new_m_s", "accel_m_s2",
                "rotation_deg", "d_cpa_new_m"):  # fmt: skip
        assert key in r
    assert r["threat"] is True and r["feasible"] is True
    assert r["t_cpa_s"] == 3.0 and abs(float(r["d_cpa_m"]) - 1.0) < 1e-12  # type: ignore[arg-type]
    assert abs(float(r["d_cpa_new_m"]) - 3.0) < 1e-9  # type: ignore[arg-type]
    assert len(r["v_new_m_s"]) == 3  # type: ignore[arg-type]


def test_bad_lines_get_errors_and_the_rest_go_on() -> None:
    lines = [
        json.dumps(GOOD),
        "",
        json.dumps({**GOOD, "p_rel_m": [30, 1]}),
        "{not json",
        json.dumps({**GOOD, "radius_m": -1}),
        json.dumps({**GOOD, "mode": "fly"}),
        json.dumps({**GOOD, "extra": 1}),
        json.dumps([1, 2, 3]),
        json.dumps({**GOOD, "v_obstacle_m_s": [1, "x", 2]}),
        json.dumps(GOOD),
    ]
    bad, res = _run(lines)
    assert bad == 7
    assert res[1] == {"line": 3, "error": "p_rel_m must be 3 finite numbers"}
    assert res[2]["line"] == 4 and "not valid JSON" in str(res[2]["error"])
    assert res[3] == {"line": 5, "error": "radius_m must be > 0 and at most 1e+06, got -1"}
    assert res[4]["line"] == 6 and "mode" in str(res[4]["error"])
    assert res[5] == {"line": 7, "error": "unknown key(s) extra"}
    assert res[6] == {"line": 8, "error": "a line must be a JSON object"}
    assert res[7] == {"line": 9, "error": "v_obstacle_m_s must be 3 finite numbers"}
    assert res[8]["threat"] is True  # the last good line still answered


def test_obstacles_altitude_and_mode_keys() -> None:
    line = {
        "v_robot_m_s": [5, 0, 0],
        "obstacles": [
            {"p_rel_m": [20, 0, -0.3], "v_obstacle_m_s": [-4, 0, 0], "radius_m": 2},
            {"p_rel_m": [60, 0, 0], "v_obstacle_m_s": [0, 0, 0], "radius_m": 1},
        ],
        "altitude_m": 3.0, "floor_m": 2.5, "mode": "speed", "accel_max_m_s2": 3.0,
        "horizon_s": 5.0,
    }  # fmt: skip
    bad, res = _run([json.dumps(line)])
    assert bad == 0
    r = res[0]
    assert r["mode"] == "speed" and r["feasible"] is True
    v = r["v_new_m_s"]
    assert 3.0 - float(v[2]) * 5.0 >= 2.5 - 1e-9  # type: ignore[index]
    acc = np.asarray(r["accel_m_s2"], dtype=np.float64)
    assert float(np.linalg.norm(acc)) <= 3.0 + 1e-9


def test_config_file_and_exit_code(tmp_path: Path) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text('mode = "speed"\nmargin_m = 1.0\n')
    inp = json.dumps(GOOD) + "\nnot json\n"
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli.main", "solve", "--config", str(cfg)],
        input=inp, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1  # one invalid line
    out = [json.loads(x) for x in proc.stdout.splitlines()]
    assert out[0]["mode"] == "speed" and out[0]["safety_radius_m"] == 4.0  # 3 + margin 1
    assert out[1]["line"] == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("horizon_s = -1\n")
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli.main", "solve", "--config", str(bad)],
        input="", capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1 and "horizon_s" in proc.stderr


def test_plot_writes_a_png(tmp_path: Path, capsys: object) -> None:
    png = tmp_path / "fig4.png"
    assert main(["solve", "--plot", str(png)]) == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_limits_and_unknown_keys_are_named_as_the_input_spells_them() -> None:
    """A huge value names the line's key (p_rel_m, not the solver's p_rel_ned_m or obstacles[0]),
    and a misspelt key inside an obstacle is refused as at the top level (it passed silently)."""
    one = {k: GOOD[k] for k in ("p_rel_m", "v_obstacle_m_s", "radius_m")}
    lines = [
        json.dumps({**GOOD, "p_rel_m": [1e300, 0, 0]}),
        json.dumps({**GOOD, "v_robot_m_s": [1e5, 0, 0]}),
        json.dumps({**GOOD, "v_obstacle_m_s": [0, 2e3, 0]}),
        json.dumps({**GOOD, "radius_m": 1e300}),
        json.dumps({"v_robot_m_s": [6, 0, 0], "obstacles": [one, {**one, "p_rel_m": [0, 0, 2e6]}]}),
        json.dumps({"v_robot_m_s": [6, 0, 0], "obstacles": [{**one, "radius_mm": 3}]}),
    ]
    bad, res = _run(lines)
    assert bad == 6
    assert [r["error"] for r in res] == [
        "p_rel_m must be 3 numbers of magnitude at most 1e+06, got [1e+300, 0, 0]",
        "v_robot_m_s must be 3 numbers of magnitude at most 1000, got [100000.0, 0, 0]",
        "v_obstacle_m_s must be 3 numbers of magnitude at most 1000, got [0, 2000.0, 0]",
        "radius_m must be > 0 and at most 1e+06, got 1e+300",
        "obstacles[1].p_rel_m must be 3 numbers of magnitude at most 1e+06, got [0, 0, 2000000.0]",
        "unknown key(s) in obstacles[0]: radius_mm",
    ]


def test_a_tiny_time_constant_is_refused_not_turned_into_a_zero_command() -> None:
    """time_constant_s = 1e-300 made dv / tau infinite and the bounded command 0 on a threat."""
    bad, res = _run([json.dumps({**GOOD, "time_constant_s": 1e-300}),
                     json.dumps({**GOOD, "time_constant_s": 0.001})])  # fmt: skip
    assert bad == 1
    assert res[0] == {"line": 1, "error": "time_constant_s must be >= 0.001, got 1e-300"}
    assert res[1]["threat"] is True
    assert abs(float(np.linalg.norm(res[1]["accel_m_s2"])) - 6.0) < 1e-9  # type: ignore[call-overload]


def test_escapes_per_line_and_in_the_config_file(tmp_path: Path) -> None:
    tilted = {**GOOD, "p_rel_m": [30, 1, 0.5]}  # slightly below: the 3D answer climbs
    bad, res = _run([
        json.dumps(tilted),
        json.dumps({**tilted, "escapes": "horizontal"}),
        json.dumps({**tilted, "escapes": "auto"}),  # no scanner here: auto is the 3D solver
        json.dumps({**tilted, "escapes": "up"}),
    ])  # fmt: skip
    assert bad == 1
    assert res[0]["v_new_m_s"][2] != 0.0  # type: ignore[index]
    assert res[1]["v_new_m_s"][2] == 0.0  # type: ignore[index]
    assert res[2] == res[0]
    assert "escapes must be one of 3d, horizontal" in str(res[3]["error"])
    cfg = tmp_path / "s.toml"
    cfg.write_text('[protection]\nescapes = "auto"\n')
    assert (
        solve_cmd.ProtectionConfig.from_toml_file(
            cfg, solve_cmd.CLI_DEFAULTS, auto_escapes="3d"
        ).escapes
        == "3d"
    )
    cfg.write_text('[protection]\nescapes = "horizontal"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli.main", "solve", "--config", str(cfg)],
        input=json.dumps(tilted), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["v_new_m_s"][2] == 0.0
