"""Type checks shared by the argument validation of the whole package.

``bool`` is a subclass of ``int``, so ``isinstance(True, int)`` holds: a flag passed where a count
belongs (``num_envs=True``) would pass a plain ``isinstance`` check. These predicates exclude it.
"""

from __future__ import annotations

import numbers

__all__ = ["is_int", "is_integral", "is_real"]


def is_int(value: object) -> bool:
    """``value`` is a Python ``int`` and not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_integral(value: object) -> bool:
    """``value`` is an integer of any kind (``int``, NumPy integers: :class:`numbers.Integral`) and
    not a ``bool``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """``value`` is a real number (``int``, ``float``, NumPy scalars: :class:`numbers.Real`) and not
    a ``bool``."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)
