"""One law for one vehicle and for a fleet: the array namespace a formula is written against. Pure.

A control law, a filter or a physics step is written once, as arithmetic on its inputs plus calls to `xp.*`;
called with `xp = SCALAR` its inputs are Python floats (one vehicle: the stack, batch, the companion), with
`xp = numpy` they are arrays of N vehicles (the fleet engine). `SCALAR` offers the few numpy functions such
code needs, with numpy's names and semantics, on floats; the branches a law has (a clip, a guard) are written
with `where`/`clip`/`minimum`/`maximum`, never with `if` on a value.
"""

from __future__ import annotations

import math
from typing import Any


class _Scalar:
    """numpy's names for the scalar operations a law uses (math underneath: exact, and fast on floats)."""

    pi = math.pi
    sqrt = staticmethod(math.sqrt)
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    tan = staticmethod(math.tan)
    arctan2 = staticmethod(math.atan2)
    arcsin = staticmethod(math.asin)
    arccos = staticmethod(math.acos)
    hypot = staticmethod(math.hypot)
    exp = staticmethod(math.exp)
    log = staticmethod(math.log)
    abs = staticmethod(abs)
    isfinite = staticmethod(math.isfinite)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return a if cond else b

    @staticmethod
    def clip(x: Any, lo: Any, hi: Any) -> Any:
        return lo if x < lo else hi if x > hi else x

    @staticmethod
    def minimum(a: Any, b: Any) -> Any:
        return a if a <= b else b

    @staticmethod
    def maximum(a: Any, b: Any) -> Any:
        return a if a >= b else b

    @staticmethod
    def sign(x: Any) -> Any:
        return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


SCALAR = _Scalar()
