"""Fixtures shared by the daemon's tests; the recording editor importable as ``mcap_edit``."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

_HERE = str(Path(__file__).parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

MakeRecordings = Callable[..., list[Path]]


@pytest.fixture
def make_recordings() -> MakeRecordings:
    """``make(directory, n, size=1000, name="run-{i:02d}.mcap")``: n files of ``size`` bytes
    named ``name.format(i=i)``, modified at 1000 + i s (the first is the oldest), as pruning
    orders recordings; returns them oldest first."""

    def make(
        directory: Path, n: int, size: int = 1000, name: str = "run-{i:02d}.mcap"
    ) -> list[Path]:
        files = []
        for i in range(n):
            f = directory / name.format(i=i)
            f.write_bytes(b"x" * size)
            os.utime(f, (1000.0 + i, 1000.0 + i))
            files.append(f)
        return files

    return make
