"""Positional constructors for frozen slot dataclasses built per scan (measurements, estimates).

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``; the slots' own
setters cost a third of that. A constructor that calls them by position must match the class's
field order exactly, so the setters are handed out only after checking it, at import time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any, TypeVar

Setter = Callable[[Any, Any], None]
T = TypeVar("T")


def slot_setters(cls: type, names: tuple[str, ...]) -> tuple[Setter, ...]:
    """The slot setters of ``cls``'s fields ``names``, which must be all its fields in order.

    ImportError otherwise, or when the class has a ``__post_init__`` (which the setters would
    skip): a positional constructor built on them would put values into the wrong fields or
    pass what the class refuses, so the module defining it must not load.
    """
    if hasattr(cls, "__post_init__"):  # its checks would be skipped: take the __init__
        raise ImportError(f"{cls.__name__} has a __post_init__: no positional constructor")
    have = tuple(f.name for f in fields(cls))
    if have != names:
        raise ImportError(
            f"a positional constructor of {cls.__name__} expects the fields {names}, "
            f"the class has {have}"
        )
    return tuple(cls.__dict__[name].__set__ for name in names)


def positional_constructor(cls: type[T]) -> Callable[..., T]:
    """``cls(*values)`` (all fields, by position in field order) through the slots' setters:
    the same instance as the frozen ``__init__`` makes, at about half its cost."""
    setters = slot_setters(cls, tuple(f.name for f in fields(cls)))  # type: ignore[arg-type]
    new = object.__new__

    def construct(*values: Any) -> T:
        obj: T = new(cls)
        for set_field, value in zip(setters, values, strict=True):
            set_field(obj, value)
        return obj

    return construct
