"""deploy/: the unit passes systemd-analyze verify; the other files are well formed."""

from __future__ import annotations

import configparser
import shutil
import subprocess
from pathlib import Path

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def _unit_lines() -> list[str]:
    return (DEPLOY / "selfprotect.service").read_text().splitlines()


def _verify(unit: Path) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("systemd-analyze")
    assert exe is not None, "systemd-analyze is needed for this check (.ci/run installs systemd)"
    return subprocess.run(
        [exe, "verify", str(unit)], capture_output=True, text=True, timeout=60, check=False
    )


def _copy_with_existing_exec(tmp_path: Path, extra: str = "") -> Path:
    # verify checks that ExecStart's binary exists: point it at one that does, keep the rest.
    out = []
    for line in _unit_lines():
        if line.startswith("ExecStart="):
            line = "ExecStart=/bin/true " + line.split(" ", 1)[1]
        out.append(line)
    unit = tmp_path / "selfprotect.service"
    unit.write_text("\n".join(out) + "\n" + extra)
    return unit


def test_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    result = _verify(_copy_with_existing_exec(tmp_path))
    assert result.returncode == 0, result.stderr
    # verify reports unknown keys and bad values as warnings on stderr with rc 0: none allowed
    assert "selfprotect.service" not in result.stderr, result.stderr


def test_verify_check_catches_a_broken_unit(tmp_path: Path) -> None:
    unit = _copy_with_existing_exec(tmp_path, extra="[Service]\nWatchdogSecc=3\n")
    result = _verify(unit)
    assert "WatchdogSecc" in result.stderr


def test_unit_has_the_required_settings() -> None:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string("\n".join(line for line in _unit_lines() if not line.startswith("DeviceAllow")))
    svc = cp["Service"]
    assert svc["Type"] == "notify"
    assert svc["Restart"] == "on-failure"
    assert svc["WatchdogSec"]
    assert "dialout" in svc["SupplementaryGroups"]
    assert svc["ProtectSystem"] == "strict"
    assert svc["StateDirectory"] == "selfprotect"
    assert set(svc["RestrictAddressFamilies"].split()) == {
        "AF_UNIX",
        "AF_INET",
        "AF_INET6",
        "AF_CAN",
        "AF_NETLINK",
    }
    allowed = [line for line in _unit_lines() if line.startswith("DeviceAllow=")]
    assert any("ttyUSB" in a for a in allowed) and any("ttyAMA" in a for a in allowed)
    assert "DeviceAllow=char-ttyTHS rw" in allowed  # a Jetson's UARTs (/dev/ttyTHS*)
    assert svc["ExecStart"].split()[0].startswith("/opt/")


def test_install_script_is_valid_bash() -> None:
    result = subprocess.run(
        ["bash", "-n", str(DEPLOY / "install.sh")], capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 0, result.stderr
    text = (DEPLOY / "install.sh").read_text()
    assert "/opt/selfprotect" in text and "venv" in text and "selfprotect.service" in text


def test_udev_rule_and_router_config() -> None:
    rules = [
        line
        for line in (DEPLOY / "99-lms291.rules").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert any('SYMLINK+="lms291"' in r for r in rules)
    for r in rules:
        for part in r.split(", "):
            assert "==" in part or "+=" in part or "=" in part, part
    cp = configparser.ConfigParser()
    cp.read(DEPLOY / "mavlink-router.conf")
    assert cp["UdpEndpoint selfprotect"]["Port"] == "14540"
    assert cp["UartEndpoint telem2"]["Baud"]


def test_unit_waits_for_the_udev_device() -> None:
    rules = [
        line
        for line in (DEPLOY / "99-lms291.rules").read_text().splitlines()
        if 'SYMLINK+="' in line and not line.startswith("#")
    ]
    assert rules and all('TAG+="systemd"' in r for r in rules)  # else no .device unit
    link = rules[0].split('SYMLINK+="', 1)[1].split('"', 1)[0]
    device_unit = f"dev-{link}.device"  # systemd's name for /dev/<link>
    unit = _unit_lines()
    after = [u for line in unit if line.startswith("After=") for u in line[6:].split()]
    wants = [u for line in unit if line.startswith("Wants=") for u in line[6:].split()]
    assert device_unit in after and device_unit in wants
    # the config's default port is that symlink
    toml = (DEPLOY / "selfprotect.toml").read_text()
    assert f'port = "/dev/{link}"' in toml


def test_unit_caches_the_compiled_kernels_in_its_cache_directory() -> None:
    # ProtectSystem=strict leaves the venv read-only: numba must be told a writable cache, and
    # it must be the unit's own CacheDirectory= (created and owned by systemd for the user).
    lines = _unit_lines()
    assert "CacheDirectory=selfprotect" in lines
    env = [line.split("=", 1)[1] for line in lines if line.startswith("Environment=")]
    cache_dirs = [e.split("=", 1)[1] for e in env if e.startswith("NUMBA_CACHE_DIR=")]
    assert len(cache_dirs) == 1 and cache_dirs[0].startswith("/var/cache/selfprotect/")
    # the JIT maps machine code executable: W^X would make every start fail
    assert "MemoryDenyWriteExecute=no" in lines
    # install.sh compiles them once, as the service user, into that same directory
    script = (DEPLOY / "install.sh").read_text()
    assert f"NUMBA_CACHE_DIR={cache_dirs[0]}" in script and "runuser -u selfprotect" in script


def test_install_script_installs_the_unit_for_its_prefix(tmp_path: Path) -> None:
    # PREFIX=... install.sh put the venv there but installed the unit as shipped, whose
    # ExecStart is /opt/selfprotect/venv/bin/selfprotect: the service would not start.
    def unit_for(prefix: str | None) -> str:
        env = {"PATH": "/usr/bin:/bin"} | ({} if prefix is None else {"PREFIX": prefix})
        result = subprocess.run(
            ["bash", str(DEPLOY / "install.sh"), "--print-unit"],
            capture_output=True, text=True, timeout=30, env=env, check=False,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        return result.stdout

    assert unit_for(None) == (DEPLOY / "selfprotect.service").read_text()
    unit = unit_for(str(tmp_path / "sp") + "/")
    assert f"ExecStart={tmp_path}/sp/venv/bin/selfprotect run --config" in unit
    assert "/opt/selfprotect" not in unit
    script = (DEPLOY / "install.sh").read_text()
    assert "render_unit > /etc/systemd/system/selfprotect.service" in script
    # and it still verifies: the rendered unit for an existing binary passes
    lines = [
        "ExecStart=/bin/true " + line.split(" ", 1)[1] if line.startswith("ExecStart=") else line
        for line in unit.splitlines()
    ]
    copy = tmp_path / "selfprotect.service"
    copy.write_text("\n".join(lines) + "\n")
    result = _verify(copy)
    assert result.returncode == 0 and "selfprotect.service" not in result.stderr, result.stderr
