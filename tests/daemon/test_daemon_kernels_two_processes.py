"""compile_kernels on a cold cache: the solver's kernels in a second process, the others here.
The two groups must import nothing of each other's (else both processes would compile the same
kernels, into the same cache files), and together they must be every kernel."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import sim_cmd

pytestmark = pytest.mark.timeout(120)


def _modules_after(imports: tuple[str, ...]) -> tuple[list[str], int]:
    code = (
        "import sys\n"
        + "".join(f"import {name}\n" for name in imports)
        + "from companion import jit\n"
        + "print(len(jit.KERNELS))\n"
        + "ours = ('companion', 'drivers', 'sitl_mock')\n"
        + "print(' '.join(m for m in sys.modules if m.startswith(ours)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=100
    ).stdout.splitlines()
    return out[1].split(), int(out[0])


def test_the_two_groups_import_nothing_of_each_other() -> None:
    others, n_others = _modules_after(sim_cmd._OTHER_KERNELS)
    solver, n_solver = _modules_after(sim_cmd._SOLVER_KERNELS)
    assert not [m for m in others if m.startswith("companion.protection")]
    assert not [m for m in solver if m.startswith(("companion.perception", "drivers", "sitl_mock"))]
    _, n_all = _modules_after(("companion.daemon.service", "sitl_mock.simulator"))
    # nearly every kernel is in one group or the other (the rest: the few the daemon's own
    # modules hold, compiled after both)
    assert n_others > 30 and n_solver > 30 and n_all - (n_others + n_solver) <= 4


def test_a_second_process_only_on_a_cold_default_cache(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    started: list[list[str]] = []

    class _Popen:
        def __init__(self, argv: list[str]) -> None:
            started.append(argv)

    monkeypatch.setattr(sim_cmd.subprocess, "Popen", _Popen)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(sim_cmd, "_cache_cold", lambda: True)
    monkeypatch.setattr(sim_cmd.os, "sched_getaffinity", lambda pid: {0, 1})
    assert sim_cmd._solver_kernels_elsewhere() is not None
    assert started[-1][1:] == ["-c", "import companion.protection"]
    monkeypatch.setattr(sim_cmd.os, "sched_getaffinity", lambda pid: {0})
    assert sim_cmd._solver_kernels_elsewhere() is None  # (one core: nothing to gain)
    monkeypatch.setattr(sim_cmd.os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(sim_cmd, "_cache_cold", lambda: False)
    assert sim_cmd._solver_kernels_elsewhere() is None
    assert len(started) == 1


def test_the_cache_is_cold_only_without_the_solvers_index(monkeypatch: pytest.MonkeyPatch) -> None:
    # this checkout's kernels are cached next to their sources (the tests imported them)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert not sim_cmd._cache_cold()
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/nonexistent")
    assert not sim_cmd._cache_cold()  # (a cache elsewhere: one process, as before)
