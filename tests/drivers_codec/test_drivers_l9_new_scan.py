"""new_scan (Scan by its slots' setters) builds the instance Scan's own __init__ builds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.lms2xx.reply_types import SCAN_FIELDS, new_scan
from drivers.lms2xx.scan import Scan


def test_scan_fields_are_new_scans_arguments() -> None:
    assert tuple(f.name for f in dataclasses.fields(Scan)) == SCAN_FIELDS


@pytest.mark.parametrize(
    "values",
    [
        (np.array([1.0, np.nan]), np.array([0, 1], np.uint8), np.array([0.0, 0.5]), "cm", 7,
         12.5, 2, True, 9, 11),
        (np.zeros(0), np.zeros(0, np.uint8), np.zeros(0), "mm", 0, -1.0, 0, False, None, None),
    ],
)  # fmt: skip
def test_new_scan_is_the_constructors(values: tuple[object, ...]) -> None:
    new = new_scan(*values)  # type: ignore[arg-type]
    want = Scan(*values)  # type: ignore[arg-type]
    assert type(new) is Scan
    for name, value in zip(SCAN_FIELDS, values, strict=True):
        assert getattr(new, name) is value  # each field set to the very object given
        assert getattr(want, name) is value
    assert repr(new) == repr(want)
    with pytest.raises(dataclasses.FrozenInstanceError):
        new.received_s = 1.0  # type: ignore[misc]
