"""What the companion estimates of its vehicle beyond the telemetry, pure: its state now (the latency predictor,
control/predict.py) and the thrust it hovers at (the hover thrust estimator, control/hover.py), with the thrust
model that follows from it. A part of `Companion` (core.py), which routes each sample and each setpoint here.
"""

from __future__ import annotations

import math

from companion.control import flight
from companion.control import hover as hv
from companion.control import predict as pred
from companion.control.translation import AttitudeThrust, Observer, VehicleModel
from companion.vehicle.dialect import hover_model
from companion.vehicle.view import VehicleView

HOVER_REPORT_MS = 1000  # the estimate to the monitor link at most this often in vehicle time (and when it changes
# what it says: converged, engaged)


def _prior(model: VehicleModel) -> float:
    return hv.model_hover(model.mass_kg, model.g_mps2, model.max_thrust_n)


class Estimates:
    """The predictor (None: no latency, the state as measured, bit for bit) and the hover estimator of one vehicle.
    `state` is what this tick's controllers read when predicted."""

    def __init__(self, latency_s: float, period_s: float, attitude_k: tuple[float, float], hover_mode: str,
                 model: VehicleModel) -> None:
        self._predictor_args = (latency_s, period_s, attitude_k)
        self.hover_mode = hover_mode
        self.report_ms = -HOVER_REPORT_MS
        self.restart(model)

    def restart(self, model: VehicleModel) -> None:
        """As at the first contact (a restarted vehicle): nothing predicted, the estimator at `model`'s hover."""
        self.predictor: pred.Predictor | None = pred.predictor(*self._predictor_args)
        self.state: flight.VehicleState | None = None
        self.hover = hv.start(self.hover_mode, _prior(model))
        self.hover_flown: float | None = None  # what `hover.in_use` gave for the thrust model (None: the prior)

    def vehicle_state(self, tel: VehicleView) -> flight.VehicleState:
        """The vehicle's state as the controllers use it: predicted over the telemetry's latency, or measured."""
        return tel.vehicle_state() if self.state is None else self.state

    def on_sample(self, tel: VehicleView, model: VehicleModel, observer: Observer | None) -> None:
        """A position sample: the model advanced to it and the state predicted from it (control/predict.py);
        restarted at the measured attitude while the vehicle does not fly our setpoints."""
        p = self.predictor
        if p is None:
            return
        att = (tel.phi_rad, tel.theta_rad, tel.psi_rad)
        p = pred.advance(p, tel.stamp_ms, att, model) if tel.actuated else pred.restart(p, att, tel.stamp_ms)
        self.predictor = p
        self.state = pred.predict(p, tel.vehicle_state(), observer.dist_mps2 if observer is not None else pred.ZERO3)

    def sent(self, att: AttitudeThrust, model: VehicleModel, now_ms: int) -> None:
        """Setpoint `att` went out: what the vehicle flies until the next sample (predictor, hover estimator)."""
        if self.predictor is not None:
            self.predictor = pred.sent(self.predictor, att, model)
        self.hover = hv.sent(self.hover, now_ms, att.thrust_norm)

    def new_prior(self, model: VehicleModel) -> None:
        """The vehicle reported its hover parameter: the dialect's thrust model `model` is the estimator's prior."""
        self.hover = hv.with_prior(self.hover, _prior(model))

    def model(self, base: VehicleModel) -> VehicleModel:
        """The flight's thrust model: `base` (the dialect's), or linear through the hover thrust being flown."""
        return hover_model(base, self.hover_flown)

    def learn(self, tel: VehicleView, now_ms: int, gated: bool, g_mps2: float
              ) -> tuple[list[str], bool, float | None]:
        """The hover estimator on this tick's sample (fused where `gated`): the events it has (converged,
        engaged), whether the thrust model changed, and the estimate to report on the monitor link (or None)."""
        ln = self.hover
        if ln.mode == "off":
            return [], False, None
        new = hv.sample(ln, now_ms, tel.vel_mps, math.cos(tel.phi_rad) * math.cos(tel.theta_rad), gated, g_mps2)
        if new is ln:
            return [], False, None
        self.hover = new
        events = []
        if new.converged and not ln.converged:
            events.append(f"hover thrust estimate {new.current:.3f} (+-{new.sigma:.3f}; prior {new.prior:.3f})")
        if new.engaged_ms is not None and ln.engaged_ms is None:
            events.append(f"hover thrust {new.current:.3f} learned in flight, not {new.prior:.3f}: flying it")
        flown = new.in_use(now_ms)
        changed = flown != self.hover_flown
        self.hover_flown = flown
        report = None
        if new.ekf is not None and (events or now_ms - self.report_ms >= HOVER_REPORT_MS):
            self.report_ms = now_ms
            report = new.current
        return events, changed, report
