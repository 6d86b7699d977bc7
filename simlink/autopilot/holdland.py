"""The vehicle's own position controller for HOLD/POSCTL (brake, level, keep altitude) and LAND (descend).

It is the companion's translational controller (`companion.translation.control`) with the vehicle's gains:
HOLD pulls the altitude back with K1 = 2, K2 = 3 (poles 1 and 2) and brakes the horizontal velocity with
K2 = 1.5 (no position term: poles 0 and 1.5); LAND tracks a descent at `land_speed_mps` with K2 = 2 on the
vertical velocity. The tilt is clipped at the vehicle's internal limit (20 deg by default), gentler than OFFBOARD.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.control.translation import AttitudeThrust, TranslationGains, VehicleModel, control
from simlink.physics.dynamics import Airframe, State, altitude_m, euler_rad, position_m, velocity_mps

HOLD_GAINS = TranslationGains(altitude_poles=(1.0, 2.0), xy_poles=(0.0, 1.5))
LAND_GAINS = TranslationGains(altitude_poles=(0.0, 2.0), xy_poles=(0.0, 1.5))
_ZERO_XY = (0.0, 0.0)


@dataclass
class HoldLand:
    """The HOLD and LAND loops of one vehicle, with the altitude HOLD keeps."""

    model: VehicleModel
    hold_gains: TranslationGains
    land_gains: TranslationGains
    land_speed_mps: float
    target_altitude_m: float = 0.0

    @classmethod
    def for_airframe(cls, airframe: Airframe, max_tilt_rad: float, land_speed_mps: float,
                     target_altitude_m: float) -> HoldLand:
        """The controller for an airframe, tilt-limited to `max_tilt_rad`, holding `target_altitude_m`."""
        model = VehicleModel(airframe.mass_kg, airframe.g_mps2, airframe.max_thrust_n)
        return cls(model, TranslationGains(HOLD_GAINS.altitude_poles, HOLD_GAINS.xy_poles, max_tilt_rad),
                   TranslationGains(LAND_GAINS.altitude_poles, LAND_GAINS.xy_poles, max_tilt_rad),
                   land_speed_mps, target_altitude_m)

    def capture(self, s: State) -> None:
        """Hold the altitude the vehicle has now (on arming and on entering HOLD/POSCTL)."""
        self.target_altitude_m = altitude_m(s)

    def hold(self, s: State) -> AttitudeThrust:
        """Brake to a stop, keep the captured altitude, keep the heading."""
        x, y, z = position_m(s)
        phi, theta, psi = euler_rad(s)
        return control((x, y, z), velocity_mps(s), phi, theta, (x, y), _ZERO_XY, _ZERO_XY, self.target_altitude_m,
                       psi, self.hold_gains, self.model)

    def land(self, s: State) -> AttitudeThrust:
        """Brake to a stop, descend at the land speed (velocity taken relative to the descent), keep the heading."""
        x, y, z = position_m(s)
        vx, vy, vz = velocity_mps(s)
        phi, theta, psi = euler_rad(s)
        return control((x, y, z), (vx, vy, vz + self.land_speed_mps), phi, theta, (x, y), _ZERO_XY, _ZERO_XY, z,
                       psi, self.land_gains, self.model)
