"""Positional constructors for frozen slot dataclasses built per scan (measurements, estimates).

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``; the slots' own
setters cost a third of that. A constructor that calls them by position must match the class's
field order exactly, so the setters are handed out only after checking it, at import time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any

Setter = Callable[[Any, Any], None]


def slot_setters(cls: type, names: tuple[str, ...]) -> tuple[Setter, ...]:
    """The slot setters of ``cls``'s fields ``names``, which must be all its fields in order.

    ImportError otherwise: a positional constructor built on them would put values into the
    wrong fields, so the module defining it must not load.
    """
    have = tuple(f.name for f in fields(cls))
    if have != names:
        raise ImportError(
            f"a positional constructor of {cls.__name__} expects the fields {names}, "
            f"the class has {have}"
        )
    return tuple(cls.__dict__[name].__set__ for name in names)
