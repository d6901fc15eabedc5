"""`Frozen`: the base of the immutable values (frozen dataclasses) of the compiled core.

A frozen dataclass compiled by mypyc (config/native.py) cannot be rebuilt the way pickle and
deepcopy rebuild a Python one (by setting its fields after creation, which it refuses), so
its values say how: a copy is the value itself (it never changes), a pickle calls the class
with its fields. The same holds for the pure-Python core, so both behave alike.
"""

from __future__ import annotations

import dataclasses
from typing import Any, cast


class Frozen:
    """Copies share the value; pickles rebuild it from its fields."""

    def __copy__(self) -> Frozen:
        """The value itself: an immutable value needs no copy."""
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> Frozen:
        """The value itself, as for `copy.copy`."""
        return self

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Rebuild by calling the class with the fields, in order."""
        fields = dataclasses.fields(cast(Any, self))
        return type(self), tuple(getattr(self, f.name) for f in fields)
