"""Weather of the fleet (placeholder: still air, exact telemetry)."""

from __future__ import annotations


class FleetAir:
    @classmethod
    def of(cls, fs):
        return None


class FleetSensors:
    @classmethod
    def of(cls, fs):
        return None
