"""slot_setters refuses a class whose __post_init__ its positional constructors would skip."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from companion.perception.slots import positional_constructor, slot_setters


@dataclass(frozen=True, slots=True)
class _Plain:
    a: float
    b: int


@dataclass(frozen=True, slots=True)
class _Checked:
    a: float

    def __post_init__(self) -> None:
        if self.a < 0:
            raise ValueError("a < 0")


def test_a_plain_class_gets_its_setters_and_constructor() -> None:
    assert len(slot_setters(_Plain, ("a", "b"))) == 2
    assert positional_constructor(_Plain)(1.5, 2) == _Plain(1.5, 2)


def test_a_class_with_a_post_init_is_refused() -> None:
    with pytest.raises(ImportError, match="__post_init__"):
        slot_setters(_Checked, ("a",))
    with pytest.raises(ImportError, match="__post_init__"):
        positional_constructor(_Checked)


def test_wrong_field_order_is_refused() -> None:
    with pytest.raises(ImportError, match="expects the fields"):
        slot_setters(_Plain, ("b", "a"))
