"""The companions' hover thrust estimators on arrays (one column per vehicle): companion/control/hover.py's
learner, its formulas called with numpy (`interval`, `ekf_update`, `departs`, `drifted`, `settled`, `blend`),
its state machine (`sample`'s fusion, `_rule`, `_convergence`, `in_use`) as selections over the vehicles, and
what companion/estimates.py `Estimates.learn` reports on the monitor link ("hover", float32, at most once a second
and at each event), which batch's metrics read as `hover_thrust.companion`.

The gate is the companion's (core.py `_learn_hover`: actuated, airborne, a phase in HOVER_LEARNING): in the fleet
every vehicle is actuated and in such a phase from the start on (READY, FLYING, ARRIVED: it does not land), so the
gate is "not on the ground" at the tick's sample (batch's EXTENDED_SYS_STATE joins the sample where it changes).

Before the start. Batch's companions fuse the hold from their first tick flying our setpoints in the air (the
handshake's: FIRST_GATED_MS) to the start; the fleet begins at the start with every vehicle at rest, so the
hold is replayed at rest (vertical velocity 0, level, the hold's thrust) through the scalar learner itself (one
replay per distinct prior, mode and thrust), and the fleet's arrays start from where it leaves them.
`setup.check` refuses what would not hold at rest before the start (a hover parameter away from the plant's
hover on a vehicle in the air, or not below it on the ground).
"""

from __future__ import annotations

import math

import numpy as np

from companion.control import hover as hv
from companion.estimates import HOVER_REPORT_MS
from mission.engines.fleet.plant import uniform

# batch's first tick whose sample a companion fuses (in the air): armed in OFFBOARD / GUIDED after the handshake
# (stream, mode, arm), by the vehicles' autopilot (tests/test_fleet_inner_loops.py pins it to batch)
FIRST_GATED_MS = {"px4": 140, "ardupilot": 160}

_STATE = ("active", "on", "prior", "lo", "hi", "has_ekf", "hover", "var", "acc_var", "residual_lpf", "ratio_lpf",
          "last_vz", "last_e3z", "last_gated", "thrust", "first_ms", "departed_ms", "engaged_ms", "base", "anchor",
          "anchor_ms", "converged", "report_ms", "reported")


def _hold(mode: str, prior: float, thrust: float, first_gated_ms: int, airborne: bool, stamps_ms: list[int],
          g: float) -> tuple[hv.Learner, int, float]:
    """The scalar learner after the hold at rest at the ticks `stamps_ms` (estimates.py `learn` then `sent` per
    tick): (learner, stamp of its last report, the value reported: nan for none)."""
    ln, report_ms, reported = hv.start(mode, prior), -HOVER_REPORT_MS, math.nan
    if mode == "off":
        return ln, report_ms, reported
    for now in stamps_ms:
        new = hv.sample(ln, now, (0.0, 0.0, 0.0), 1.0, airborne and now >= first_gated_ms, g)
        event = (new.converged and not ln.converged) or (new.engaged_ms is not None and ln.engaged_ms is None)
        if new.ekf is not None and (event or now - report_ms >= HOVER_REPORT_MS):
            report_ms, reported = now, float(np.float32(new.current))
        flown = new.in_use(now)
        ln = hv.sent(new, now, thrust if flown is None else flown)  # at rest the hold's thrust is the hover flown
    return ln, report_ms, reported


class FleetHover:
    """Every vehicle's learner (hover.Learner's fields as arrays; -1 for a stamp not set, nan for none) and its
    last report. `sample` then `sent` per control tick, as the companion's."""

    def __init__(self, modes: list[str], priors: np.ndarray, hold_thrust: np.ndarray, airborne: np.ndarray,
                 g: np.ndarray, first_gated_ms: int, stamps_ms: list[int]) -> None:
        """The learners at the start tick, after the hold at rest at the ticks `stamps_ms` before it (every
        vehicle's prior, hold thrust, whether in the air, g: arrays)."""
        self.g = uniform(g)
        self.last_ms = stamps_ms[-1]
        cache: dict[tuple, tuple[hv.Learner, int, float]] = {}
        rows = []
        for mode, prior, thrust, air, g_i in zip(modes, priors.tolist(), hold_thrust.tolist(), airborne.tolist(),
                                                 g.tolist()):
            key = (mode, prior, thrust, air, g_i)
            if key not in cache:
                cache[key] = _hold(mode, prior, thrust, first_gated_ms, air, stamps_ms, g_i)
            ln, report_ms, reported = cache[key]
            f = ln.ekf if ln.ekf is not None else hv.ekf_start(prior)
            none = -1
            rows.append((mode != "off", mode == "on", prior, *hv.ekf_range(prior), ln.ekf is not None, f.hover,
                         f.var, f.acc_var, f.residual_lpf, f.ratio_lpf, ln.last_vz, ln.last_e3z, ln.last_gated,
                         ln.thrust, ln.first_ms, none if ln.departed_ms is None else ln.departed_ms,
                         none if ln.engaged_ms is None else ln.engaged_ms, ln.base, ln.anchor, ln.anchor_ms,
                         ln.converged, report_ms, reported))
        cols = list(zip(*rows))
        for name, col in zip(_STATE, cols):
            dtype = bool if name in ("active", "on", "has_ekf", "last_gated", "converged") else \
                np.int64 if name.endswith("_ms") else float
            setattr(self, name, np.array(col, dtype=dtype))
        self.any_active = bool(self.active.any())

    def select(self, keep: np.ndarray) -> None:
        for name in _STATE:
            setattr(self, name, getattr(self, name)[keep])

    def sample(self, now_ms: int, vel: tuple[np.ndarray, np.ndarray, np.ndarray], e3z: np.ndarray,
               gated: np.ndarray) -> np.ndarray | None:
        """One sample per vehicle (paper frame, z up; e3z = cos phi cos theta measured), as hover.sample and
        Estimates.learn: the interval fused where it qualifies, the mode's rule, the convergence test, the report;
        returns the hover thrust flown where the estimate is engaged (nan elsewhere), None if none is."""
        p = hv.HOVER
        dt = (now_ms - self.last_ms) / 1000.0
        vx, vy, vz = vel
        with np.errstate(invalid="ignore", divide="ignore"):
            ok, acc_z, thrust_z, scale = hv.interval(gated, self.last_gated, dt, vz, self.last_vz, vx, vy, self.thrust,
                                                     e3z, self.last_e3z, p, np)
            ok &= self.active
            events = np.zeros_like(ok)
            if ok.any():
                self._fuse(ok, acc_z, thrust_z, scale, dt, now_ms)
                events = self._rule(ok, now_ms) | self._convergence(ok, now_ms)
            report = self.has_ekf & self.active & (events | (now_ms - self.report_ms >= HOVER_REPORT_MS))
            if report.any():
                self.report_ms = np.where(report, now_ms, self.report_ms)
                self.reported = np.where(report, self.hover.astype(np.float32).astype(float), self.reported)
            self.last_ms, self.last_vz, self.last_e3z, self.last_gated = now_ms, vz, e3z, gated
            engaged = self.engaged_ms >= 0
            if not engaged.any():
                return None
            return np.where(engaged, hv.blend(self.base, self.hover, now_ms, self.engaged_ms, p, np), math.nan)

    def _fuse(self, ok: np.ndarray, acc_z: np.ndarray, thrust_z: np.ndarray, scale: np.ndarray, dt: float,
              now_ms: int) -> None:
        """hover.ekf_fuse where `ok` (a filter not started yet starts at the prior: ekf_start's values); the first
        fused interval's stamp (a filter is started exactly where first_ms is set)."""
        p = hv.HOVER
        state = self.hover, self.var, self.acc_var, self.residual_lpf, self.ratio_lpf
        if not self.has_ekf.all():
            started = self.has_ekf
            start = (np.clip(self.prior, 0.1, 0.9), p.initial_std * p.initial_std, p.acc_var_init, 0.0, 0.0)
            state = tuple(np.where(started, x, x0) for x, x0 in zip(state, start))
        new = hv.ekf_update(*state, acc_z, thrust_z, scale, dt, self.lo, self.hi, self.g, p, np)[:5]
        if not ok.all():
            new = tuple(np.where(ok, x, x_old) for x, x_old in zip(new, (self.hover, self.var, self.acc_var,
                                                                          self.residual_lpf, self.ratio_lpf)))
        if not self.has_ekf.all():
            self.first_ms = np.where(ok & ~self.has_ekf, now_ms, self.first_ms)
            self.has_ekf = self.has_ekf | ok
        self.hover, self.var, self.acc_var, self.residual_lpf, self.ratio_lpf = new

    def _rule(self, ok: np.ndarray, now_ms: int) -> np.ndarray:
        """hover._rule where an interval was fused; returns where the estimate was engaged now."""
        p = hv.HOVER
        free = ok & (self.engaged_ms < 0)
        if not free.any():
            return free
        auto = free & ~self.on
        away = hv.departs(self.hover, self.var, self.prior, p, np)
        departed = self.departed_ms >= 0
        begins = auto & away & ~departed & (now_ms - self.first_ms <= p.engage_window_ms)
        held = auto & away & departed & (now_ms - self.departed_ms >= p.engage_hold_ms)
        self.departed_ms = np.where(auto & ~away, -1, np.where(begins, now_ms, self.departed_ms))
        engage = (free & self.on) | held
        self.engaged_ms = np.where(engage, now_ms, self.engaged_ms)
        self.base = np.where(engage, self.prior, self.base)
        return engage

    def _convergence(self, ok: np.ndarray, now_ms: int) -> np.ndarray:
        """hover._convergence where an interval was fused; returns where it converged now."""
        p = hv.HOVER
        test = ok & ~self.converged
        if not test.any():
            return test
        moved = test & hv.drifted(self.hover, self.anchor, p, np)
        now_converged = test & ~moved & hv.settled(self.hover, self.var, now_ms, self.anchor_ms, p, np)
        self.anchor = np.where(moved, self.hover, self.anchor)
        self.anchor_ms = np.where(moved, now_ms, self.anchor_ms)
        self.converged = self.converged | now_converged
        return now_converged

    def sent(self, thrust_norm: np.ndarray) -> None:
        """The setpoints of this tick went out: their collective thrust is flown until the next sample (every
        sample is followed by its setpoints in the fleet: the scalar learner's nan between them never shows)."""
        self.thrust = thrust_norm
