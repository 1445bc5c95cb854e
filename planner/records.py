"""Building the planner's frozen result records on the per-cycle path."""

from __future__ import annotations

from typing import TypeVar

_T = TypeVar("_T")


def construct(cls: type[_T], **fields: object) -> _T:
    """A frozen dataclass built without its per-field `object.__setattr__` (several us per record of a dozen
    fields, every cycle). Only for this package's frozen dataclasses (no slots), called with every field by
    name and each value already what the class holds: `__init__` and `__post_init__` do not run. The fields
    are still frozen after."""
    instance = cls.__new__(cls)
    instance.__dict__.update(fields)
    return instance
