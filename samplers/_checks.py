"""Checks of the options a user passes to a sampler's public entry points.

Each raises :class:`ValueError` saying which option was wrong, what was
expected and what was given.  They run on host values when a sampler is
configured, never on traced values inside compiled code.
"""

from __future__ import annotations

import math
import numbers
import operator

import numpy as np

SEED_MAX = 2**32 - 1


def integer(name: str, value, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as a Python int, if it is an integer (a Python, NumPy or 0-d
    JAX integer; not a bool, not a float) within ``[minimum, maximum]``."""
    ok = not isinstance(value, (bool, np.bool_))
    if ok:
        try:
            value = operator.index(value)  # ints, NumPy and 0-d JAX integers; not 8.5, not 8.0
        except TypeError:
            ok = False
    if ok:
        ok = (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    if not ok:
        bounds = (f" in [{minimum}, {maximum}]" if minimum is not None and maximum is not None
                  else f" >= {minimum}" if minimum is not None else f" <= {maximum}" if maximum is not None else "")
        raise ValueError(f"{name} must be an integer{bounds}, got {value!r}")
    return value


def real(name: str, value, *, above: float | None = None, at_most: float | None = None,
         below: float | None = None) -> float:
    """``value`` as a float, if it is a finite real number with
    ``above < value``, ``value <= at_most`` and ``value < below`` (each bound optional)."""
    given = value
    ok = not isinstance(value, (bool, np.bool_)) and (
        isinstance(value, numbers.Real)
        or (getattr(value, "ndim", None) == 0 and np.issubdtype(getattr(value, "dtype", object), np.number)
            and not np.issubdtype(value.dtype, np.complexfloating)))
    if ok:
        value = float(value)
        ok = (math.isfinite(value) and (above is None or value > above) and (at_most is None or value <= at_most)
              and (below is None or value < below))
    if not ok:
        top = at_most if at_most is not None else below
        close = "]" if at_most is not None else ")"
        if above is not None and top is not None:
            where = f" in ({above:g}, {top:g}{close}"
        elif above is not None:
            where = f" > {above:g}"
        elif top is not None:
            where = f" {'<=' if at_most is not None else '<'} {top:g}"
        else:
            where = ""
        raise ValueError(f"{name} must be a finite number{where}, got {given!r}")
    return value


def choice(name: str, value, options) -> str:
    """``value`` if it is one of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{name} {value!r}: expected one of {', '.join(map(str, options))}")
    return value


def seed(name: str, value) -> int:
    """A seed: an integer in [0, 2³² − 1]."""
    return integer(name, value, minimum=0, maximum=SEED_MAX)
