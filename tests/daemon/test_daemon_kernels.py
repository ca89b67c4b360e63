"""companion.jit: kernels compile at import for one signature, cache where the unit says, and
still work (uncached, with a warning) when no cache location is writable."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numba
import numpy as np
import pytest

import companion.jit as jit

ROOT = Path(__file__).resolve().parents[2]

_MODULE = textwrap.dedent(
    """
    import numpy as np
    from companion.jit import KERNELS, kernel

    @kernel("float64(float64[:])")
    def total_kernel(a):
        t = 0.0
        for x in a:
            t += x
        return t

    print(total_kernel(np.arange(4.0)), len(KERNELS))
    """
)


def _run_module(tmp_path: Path, cache_dir: Path) -> subprocess.CompletedProcess[str]:
    (tmp_path / "kmod.py").write_text(_MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), PYTHONPATH=f"{tmp_path}:{ROOT}")
    return subprocess.run(
        [sys.executable, "-c", "import kmod"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_kernel_is_compiled_for_its_signature_only() -> None:
    @jit.kernel("float64(float64[:], float64)")
    def scaled_sum_kernel(a: Any, k: float) -> float:
        t = 0.0
        for x in a:
            t += k * x
        return t

    assert scaled_sum_kernel(np.array([1.0, 2.0, 3.5]), 2.0) == 13.0
    # another dtype does not compile a second version mid-flight: it is refused
    with pytest.raises(TypeError):
        scaled_sum_kernel(np.array([1, 2, 3]), 2.0)
    assert any(name.endswith("scaled_sum_kernel") for name in jit.KERNELS)


def test_kernels_of_the_service_are_compiled_at_import() -> None:
    # in a process of its own: this test session imports the simulator's kernels too
    probe = (
        "import json, companion.daemon.service, companion.jit as j; "
        "print(json.dumps({n: len(k.signatures) for n, k in j.KERNELS.items()}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    kernels = json.loads(out.stdout)
    # perception and the solver (the scan -> setpoint path) are compiled before anything runs
    for package in ("companion.perception.", "companion.protection."):
        assert any(n.startswith(package) for n in kernels), (package, kernels)
    assert not any(n.startswith("sitl_mock") for n in kernels)  # the service has no simulator
    # each exactly once, for its one signature: nothing is left to compile mid-flight
    assert set(kernels.values()) == {1}


def test_cache_goes_to_numba_cache_dir(tmp_path: Path) -> None:
    # the systemd unit sets NUMBA_CACHE_DIR to its CacheDirectory=: the cache must land there
    cache = tmp_path / "cache"
    first = _run_module(tmp_path, cache)
    assert first.returncode == 0, first.stderr
    assert first.stdout.split()[0] == "6.0"
    cached = sorted(p.name for p in cache.rglob("*") if p.suffix in (".nbi", ".nbc"))
    assert any(n.endswith(".nbi") for n in cached) and any(n.endswith(".nbc") for n in cached)
    second = _run_module(tmp_path, cache)  # loads what the first run wrote
    assert second.returncode == 0, second.stderr
    assert second.stdout.split()[0] == "6.0"


def test_no_writable_cache_still_compiles_and_warns(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    real_njit = numba.njit

    def njit_without_locator(*args: Any, **kwargs: Any) -> Any:
        if kwargs.get("cache"):

            def fail(fn: Any) -> Any:
                raise RuntimeError(f"cannot cache function {fn.__name__!r}: no locator available")

            return fail
        return real_njit(*args, **kwargs)

    monkeypatch.setattr(jit.numba, "njit", njit_without_locator)
    monkeypatch.setattr(jit, "_warned_no_cache", False)
    with caplog.at_level(logging.WARNING, logger="companion.jit"):

        @jit.kernel("int64(int64)")
        def twice_kernel(x: int) -> int:
            return 2 * x

    assert twice_kernel(21) == 42
    assert "NUMBA_CACHE_DIR" in caplog.text


def test_other_compile_errors_are_not_swallowed(monkeypatch: pytest.MonkeyPatch) -> None:
    def njit_broken(*args: Any, **kwargs: Any) -> Any:
        def fail(fn: Any) -> Any:
            raise RuntimeError("something else went wrong")

        return fail

    monkeypatch.setattr(jit.numba, "njit", njit_broken)
    with pytest.raises(RuntimeError, match="something else"):

        @jit.kernel("int64(int64)")
        def unused_kernel(x: int) -> int:
            return x
