"""One law for one vehicle and for a fleet: the array namespace a formula is written against. Pure.

A control law, a filter or a physics step is written once, as arithmetic on its inputs plus calls to `xp.*`;
called with `xp = SCALAR` its inputs are Python floats (one vehicle: the stack, batch, the companion), with
`xp = numpy` they are arrays of N vehicles (the fleet engine). `SCALAR` offers the few numpy functions such
code needs, with numpy's names, on floats; the branches a law has (a clip, a guard) are written with
`where`/`clip`/`minimum`/`maximum`, never with `if` on a value. Parameters (gains, airframe) are floats for
one vehicle and floats or per-vehicle arrays for a fleet: the same dataclasses hold either.

Bits. On floats every function is the `math` one (or Python's own comparison), so scalar code written against
`SCALAR` keeps the bits it had when it called `math` directly: write the arithmetic in the same order
(`a * b + c`, not `c + a * b`). `minimum(a, b)` / `maximum(a, b)` are Python's `min(a, b)` / `max(a, b)` (the
first argument unless the second is strictly smaller / larger: a NaN first argument propagates, as numpy's,
a NaN second argument does not); `clip` is `lo if x < lo else hi if x > hi else x` (NaN propagates, as
numpy's); `floor` is `math.floor` (an int, which converts exactly below 2^53). `where` evaluates both of its
branches (Python evaluates arguments before the call): a guarded branch must be finite for every input (divide
by `where(ok, x, 1.0)`, not by x). numpy's transcendental functions may differ from libm by an ulp, so the fleet
agrees with the scalar path to rounding, not bitwise.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable
from typing import Any


def _where(cond: Any, a: Any, b: Any) -> Any:
    return a if cond else b


def _clip(x: Any, lo: Any, hi: Any) -> Any:
    return lo if x < lo else hi if x > hi else x


def _minimum(a: Any, b: Any) -> Any:
    return b if b < a else a


def _maximum(a: Any, b: Any) -> Any:
    return b if b > a else a


def _sign(x: Any) -> Any:
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


def piecewise(xp: Any, cond: Any, if_true: Callable[[Any], tuple], if_false: Callable[[Any], tuple], x: Any
              ) -> tuple:
    """The results (a tuple) of `if_true(x)` where `cond` holds and of `if_false(x)` elsewhere, each evaluated
    only on the elements it applies to: a branch that would cancel or overflow elsewhere, or costs, is not
    evaluated there (on floats: the plain `if`)."""
    if xp is SCALAR:
        return if_true(x) if cond else if_false(x)
    if cond.all():
        return if_true(x)
    if not cond.any():
        return if_false(x)
    out = []
    for a, b in zip(if_true(x[cond]), if_false(x[~cond])):
        o = xp.empty_like(x, dtype=float)
        o[cond], o[~cond] = a, b
        out.append(o)
    return tuple(out)


SCALAR: Any = types.ModuleType("SCALAR", "numpy's names on floats (a module object: the fastest attribute lookup)")
SCALAR.__dict__.update(
    pi=math.pi, sqrt=math.sqrt, sin=math.sin, cos=math.cos, tan=math.tan, arctan2=math.atan2, arcsin=math.asin,
    arccos=math.acos, hypot=math.hypot, exp=math.exp, expm1=math.expm1, log=math.log, floor=math.floor, abs=abs,
    isfinite=math.isfinite, isnan=math.isnan, where=_where, clip=_clip, minimum=_minimum,
    maximum=_maximum, sign=_sign,
)
