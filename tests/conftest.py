"""Shared test configuration."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import sitl_mock

# CI runs on 2 cores; keep property tests bounded and free of wall-clock deadlines. CI is the
# gate a change must pass, so it draws the same examples every run (derandomize): only a change
# of code can turn it red. Development runs draw new examples each time and keep exploring
# (a failure they find prints the example to pin with @example).
settings.register_profile(
    "ci",
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.register_profile("dev", max_examples=100, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


# -- shared by the tests that fly a second scanner or inject a live pipeline fault

_REAR_SCANNER = (
    '\n[[scanner]]\nname = "rear"\nposition_body_m = [-0.2, 0.0, 0.05]\n'
    'orientation_rpy_deg = [0.0, 0.0, 180.0]\nangle_deg = 180\nresolution_deg = 0.5\nunit = "cm"\n'
)


@pytest.fixture
def two_scanner_scenario(tmp_path: Path) -> Path:
    """The shipped head-on scenario with a second, rear-facing scanner ("rear")."""
    text = (Path(sitl_mock.__file__).parent / "scenarios" / "head_on.toml").read_text()
    scenario = tmp_path / "two_scanners.toml"
    scenario.write_text(text.replace("\n[world]", _REAR_SCANNER + "\n[world]", 1))
    return scenario


class FailsOnce:
    """Wraps a pipeline's solver: its ``nth`` call raises (a solver bug on one scan)."""

    def __init__(self, solve: Any, nth: int) -> None:
        self.solve, self.nth, self.calls = solve, nth, 0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if self.calls == self.nth:
            raise ZeroDivisionError("injected solver fault")
        return self.solve(*args, **kwargs)


@pytest.fixture
def fails_once() -> type[FailsOnce]:
    """:class:`FailsOnce` (a class, for the tests' isinstance checks)."""
    return FailsOnce


@pytest.fixture
def fly_with_solver_fault(fails_once: type[FailsOnce]) -> Any:
    """A --fast head-on flight recorded to ``path`` whose live pipeline's 40th solve raises
    (one ``pipeline_error`` event): ``fly(path, duration_s)`` gives its outcome."""
    from companion.daemon.sim_fast import FastControls, FastRun, fly_fast
    from sitl_mock.scenario import load_scenario

    def hook(c: FastControls) -> None:
        core = c.service.core
        if core is not None and not isinstance(core.pipeline.solve, fails_once):
            core.pipeline.solve = fails_once(core.pipeline.solve, nth=40)

    def fly(path: Path, duration_s: float) -> Any:
        return fly_fast(
            FastRun(load_scenario("head_on"), record_file=path, on_step=hook, duration_s=duration_s)
        )

    return fly


# -- a small recording written by the Recorder itself: random scanner and MAVLink bytes and a
# decision every third frame, in small chunks (the reader's and damage tests cut and flip it)


def _write_synthetic_recording(
    path: Path,
    *,
    frames: int = 400,
    seed: int = 1,
    compression: str = "zstd",
    metadata: dict[str, str] | None = None,
) -> Path:
    from companion.recording.recorder import Recorder

    now = [0.0]
    rec = Recorder(
        path,
        clock=lambda: now[0],
        chunk_size_bytes=2048,
        compression=compression,
        metadata=metadata if metadata is not None else {"config": "{}"},
    )
    rng = np.random.default_rng(seed)
    for i in range(frames):
        now[0] = i * 0.013
        rec.raw("/scanner/front/rx", rng.bytes(int(rng.integers(1, 300))), now[0])
        rec.raw("/mavlink/rx", rng.bytes(40), now[0])
        if i % 3 == 0:
            rec.json("/decisions", {"seq": i, "time_s": now[0]}, now[0])
        rec.tick(now[0], idle=True)
    rec.close()
    return path


@pytest.fixture
def synthetic_recording() -> Any:
    """:func:`_write_synthetic_recording` (path, frames=, seed=, compression=, metadata=)."""
    return _write_synthetic_recording
