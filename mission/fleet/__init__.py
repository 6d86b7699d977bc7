"""The fleet engine."""

from __future__ import annotations

from ..spec import Mission
from .engine import Fleet
from .setup import build


def fly_missions(missions: list[Mission], protocols: list[bool]) -> list[dict]:
    return Fleet(build(missions, protocols)).run()
