"""`rendezvous verify RUN_DIR`: re-run each companion's control core over its logs and compare the setpoints.

Per companion: merge its vehicle-link and peer-link tlogs by stamp (= its wall-clock order), feed every received
frame to a fresh `Companion` core built from the run's mission.toml, poll where it sent a setpoint (now_wall_s =
that record's stamp), and compare the SET_ATTITUDE_TARGET it produces with the recorded one, in order: payload
bytes must be equal for a lockstep run; otherwise time_boot_ms equal and q, thrust within `--tolerance`.

Exit codes: 0 every setpoint regenerated; 1 a divergence; 2 unusable input (one line on stderr); 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.link import frame as wire
from companion.link.codec import MAV, Codec
from companion.link.tlog import TlogScan
from mission.spec.schema import Mission
from mission.stack.rundir import InputError, RunDir, scan_log

COMPANION_COMPONENT = MAV.MAV_COMP_ID_ONBOARD_COMPUTER
REALTIME_TOLERANCE = 1e-3  # default |q_i| and |thrust| tolerance of verify on a non-lockstep run
VEHICLE_LINK, PEER_LINK = 0, 1  # which log a merged record came from (vehicle first at equal stamps)
WAKES_PER_SETPOINT = 3  # a recorded setpoint proves its tick ran: let the core's own wake times pass this often


@dataclass
class VerifyResult:
    """Outcome of re-running one companion's control core over its logs."""

    vehicle_id: int
    compared: int = 0
    max_diff: float = 0.0
    divergence: str | None = None
    notes: list[str] = field(default_factory=list)

    def line(self, exact: bool) -> str:
        """One summary line."""
        if self.divergence:
            return f"v{self.vehicle_id}: DIVERGED after {self.compared} matching setpoints: {self.divergence}"
        how = "bitwise equal" if exact else f"max |diff| {self.max_diff:.3g}"
        return f"v{self.vehicle_id}: {self.compared} setpoints regenerated ({how})"


def _setpoint_diff(a: Any, b: Any) -> float:
    """Largest absolute difference of the quaternion components and the thrust of two setpoints."""
    return max([abs(x - y) for x, y in zip(a.q, b.q, strict=True)] + [abs(a.thrust - b.thrust)])


def _describe_setpoint(msg: Any) -> str:
    """A setpoint as text, to the last float32 digit."""
    q = ", ".join(f"{x:.9g}" for x in msg.q)
    return f"q=[{q}] thrust={msg.thrust:.9g}"


def _session_of(frame: bytes) -> int | None:
    """custom_mode of a HEARTBEAT frame (the companion's session nonce), or None if it does not decode."""
    msgs = Codec(255, 0).parse(frame)
    return msgs[0].custom_mode if msgs and msgs[0].get_msgId() == MAV.MAVLINK_MSG_ID_HEARTBEAT else None


def _merged(vehicle_records: list[tuple[int, bytes]],
            peer_records: list[tuple[int, bytes]]) -> list[tuple[int, int, int, bytes]]:
    """(stamp us, link, index, frame) of both logs in the companion's wall-clock order."""
    return sorted([(s, VEHICLE_LINK, i, fr) for i, (s, fr) in enumerate(vehicle_records)]
                  + [(s, PEER_LINK, i, fr) for i, (s, fr) in enumerate(peer_records)])


class SetpointCheck:
    """A fresh companion core fed one companion's recorded inputs, checking each recorded setpoint in turn."""

    def __init__(self, m: Mission, vehicle_id: int, cfg: Any, tolerance: float | None, start_us: int) -> None:
        self.m = m
        self.vid = vehicle_id
        self.cfg = cfg
        self.tolerance = tolerance
        self.start_us = start_us
        self.now_utc_s = 0.0  # the recorded wall clock (tlog stamps are UTC): what a signed core's clocks read
        self.core = self._fresh_core()
        self.dec = Codec(255, 0)
        self.session_id: int | None = None  # our HEARTBEAT's custom_mode: a new value = a restarted process
        self.generated: deque[bytes] = deque()
        self.res = VerifyResult(vehicle_id)

    def _fresh_core(self) -> Any:
        """A new core on the recorded clock (a restarted companion process starts from one too)."""
        from companion.core import Companion

        return Companion(self.cfg, clock_utc=lambda: self.now_utc_s)

    def where(self, stamp_us: int) -> str:
        """A record's place in the log, by recorded wall time."""
        return f"wall +{(stamp_us - self.start_us) / 1e6:.3f} s into the log"

    def step(self, stamp_us: int, link: int, frame: bytes) -> bool:
        """Feed one record: a received frame goes to the core, a sent setpoint is checked; False on divergence."""
        now_wall_s = self.now_utc_s = stamp_us / 1e6
        sysid, compid = wire.sender(frame)
        msgid = wire.msg_id(frame)
        if not (sysid == self.vid and (link == PEER_LINK or compid == COMPANION_COMPONENT)):
            if link == VEHICLE_LINK:
                self.core.on_vehicle_datagram(frame, now_wall_s)
            else:
                self.core.on_peer_datagram(frame)
            return True
        if msgid == MAV.MAVLINK_MSG_ID_HEARTBEAT and link == VEHICLE_LINK:
            self._follow_session(frame, stamp_us)
        if msgid != MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET or link != VEHICLE_LINK:
            return True
        self._regenerate(now_wall_s)
        return self._check(frame, stamp_us)

    def _follow_session(self, heartbeat: bytes, stamp_us: int) -> None:
        """A new session nonce in our HEARTBEAT: the companion process was restarted; so is the core."""
        session = _session_of(heartbeat)
        if session is not None and self.session_id is not None and session != self.session_id:
            self.res.notes.append(f"companion restarted at {self.where(stamp_us)}: "
                                  "later setpoints checked against a fresh core")
            self.core = self._fresh_core()
            self.generated.clear()
        if session is not None:
            self.session_id = session

    def _collect(self, now_wall_s: float) -> None:
        """Poll the core; keep the setpoints it sends to the vehicle."""
        for dest, fr in self.core.poll(now_wall_s):
            if dest == "vehicle" and wire.msg_id(fr) == MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
                self.generated.append(fr)

    def _regenerate(self, now_wall_s: float) -> None:
        """Poll where the log proves a control tick ran; if the core still waits (its peer wait is wall-clock),
        the record shows the original stopped waiting by now: let its wake time pass."""
        self._collect(now_wall_s)
        for _ in range(WAKES_PER_SETPOINT):
            if self.generated:
                break
            wake_wall_s = self.core.next_wake(now_wall_s)
            if not math.isfinite(wake_wall_s):
                break
            now_wall_s = max(now_wall_s, wake_wall_s)
            self._collect(now_wall_s)

    def _check(self, frame: bytes, stamp_us: int) -> bool:
        """Compare the recorded setpoint `frame` with the next regenerated one; False (and the divergence) if not
        equal (exact) or not within the tolerance."""
        rec = (self.dec.parse(frame) or [None])[0]
        if rec is None:
            self.res.notes.append(f"recorded setpoint at {self.where(stamp_us)} does not decode; skipped")
            return True
        t_s = rec.time_boot_ms / 1000.0
        utc_ms = self.core.time.utc_ms(rec.time_boot_ms)  # the common time base: mission time = UTC - the epoch
        after = "" if utc_ms is None else \
            f"t={(utc_ms - self.m.epoch_utc_ms) / 1000.0 - self.m.start_s:.3f} s after the start, "
        when = f"vehicle time {t_s:.3f} s ({after}{self.where(stamp_us)})"
        if not self.generated:
            self.res.divergence = (f"at {when}: recorded SET_ATTITUDE_TARGET {_describe_setpoint(rec)} but the core "
                                   f"produced no setpoint (phase {self.core.phase})")
            return False
        gen_frame = self.generated.popleft()
        gen = self.dec.parse(gen_frame)[0]
        tol = self.tolerance
        if tol is None:
            same = wire.payload(gen_frame) == wire.payload(frame)
            diff = 0.0 if same else math.inf
        else:
            diff = _setpoint_diff(gen, rec)
            same = gen.time_boot_ms == rec.time_boot_ms and diff <= tol
        if not same:
            d = _setpoint_diff(gen, rec)
            extra = "" if gen.time_boot_ms == rec.time_boot_ms else f" for time_boot_ms {gen.time_boot_ms}"
            self.res.divergence = (f"at {when}: recorded SET_ATTITUDE_TARGET {_describe_setpoint(rec)} vs "
                                   f"regenerated {_describe_setpoint(gen)}{extra} (max |diff| {d:.3g}"
                                   + (f" > tolerance {tol:g})" if tol is not None else ", exact required)"))
            return False
        self.res.max_diff = max(self.res.max_diff, diff)
        self.res.compared += 1
        return True


def verify_companion(m: Mission, vid: int, vehicle_records: list[tuple[int, bytes]],
                     peer_records: list[tuple[int, bytes]], *, protocol: bool,
                     tolerance: float | None = None, peer_wait: bool | None = None) -> VerifyResult:
    """Feed one companion's recorded inputs through a fresh core and compare its setpoints with the recorded ones.

    `tolerance` None: exact (payload bytes equal); otherwise time_boot_ms equal and q, thrust within it.
    `peer_wait` None: the lockstep same-tick wait as the mission's clock implies (False = `--no-peer-wait`).
    """
    from mission.spec.build import companion_config

    cfg = companion_config(m, vid, protocol=protocol, lockstep=peer_wait)
    merged = _merged(vehicle_records, peer_records)
    check = SetpointCheck(m, vid, cfg, tolerance, merged[0][0] if merged else 0)
    stamp_us = check.start_us
    try:
        for stamp_us, link, _, frame in merged:
            if not check.step(stamp_us, link, frame):
                return check.res
    except Exception as exc:  # noqa: BLE001 - the core under test failing on recorded input is a divergence
        check.res.divergence = (f"at {check.where(stamp_us)} the control core raised "
                                f"{type(exc).__name__}: {exc}")
        return check.res
    if check.generated:
        check.res.notes.append(f"{len(check.generated)} regenerated setpoint(s) after the last recorded one "
                               "(log ends)")
    return check.res


def _companion_logs(run: RunDir, m: Mission, vid: int, warnings: list[str]) -> tuple[TlogScan, TlogScan]:
    """Companion `vid`'s vehicle-link and peer-link logs; raises InputError if the vehicle link has no setpoint."""
    vpath = run.companion_tlog(vid, "vehicle")
    ppath = run.companion_tlog(vid, "peers")
    if not vpath.exists():
        raise InputError(f"{vpath}: missing (verify needs each companion's vehicle-link tlog)")
    vscan = scan_log(vpath, warnings)
    if not vscan.records:
        raise InputError(f"{vpath}: {vscan.problem()}")
    ours = (vid, COMPANION_COMPONENT)
    if not any(wire.sender(f) == ours and wire.msg_id(f) == MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
               for _, f in vscan.records):
        raise InputError(f"{vpath}: no SET_ATTITUDE_TARGET sent by companion {vid} in the log"
                         + (f" ({vscan.problem()})" if vscan.problem() else ""))
    pscan = scan_log(ppath, warnings) if ppath.exists() else TlogScan()
    if not ppath.exists() and len(m.vehicles) > 1:
        warnings.append(f"{ppath.name}: missing; verifying without peer distances")
    return vscan, pscan


def verify(run_dir: Path, *, mission_file: Path | None = None, protocol: str = "auto",
           tolerance: float | None = None, vehicle: int | None = None,
           peer_wait: str = "auto") -> tuple[list[VerifyResult], list[str], bool]:
    """Verify every companion of a run directory; returns (results, warnings, exact). Raises InputError.

    `peer_wait` "auto": the mission's (lockstep waits for the peers' same tick); "on"/"off" force it. The core is
    polled only at recorded setpoints, so the wall-clock wait cannot make it fire early and rarely matters.
    """
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: not a run directory")
    run = RunDir(run_dir)
    m = run.load_mission(mission_file)
    proto = run.recorded_protocol(m, protocol)
    exact = tolerance is None and m.clock == "lockstep"
    tol = None if exact else (REALTIME_TOLERANCE if tolerance is None else tolerance)
    ids = [v.id for v in m.vehicles if vehicle is None or v.id == vehicle]
    if not ids:
        raise InputError(f"--vehicle {vehicle}: not a vehicle of mission {m.name!r} (ids {m.ids})")
    wait = m.clock == "lockstep" if peer_wait == "auto" else peer_wait == "on"
    warnings: list[str] = []
    results = []
    for vid in ids:
        vscan, pscan = _companion_logs(run, m, vid, warnings)
        results.append(verify_companion(m, vid, vscan.records, pscan.records, protocol=proto, tolerance=tol,
                                        peer_wait=wait))
    return results, warnings, exact


def cmd_verify(args: argparse.Namespace) -> int:
    """`rendezvous verify`."""
    if args.tolerance is not None and not args.tolerance >= 0:
        print(f"error: --tolerance: must be >= 0, got {args.tolerance}", file=sys.stderr)
        return 2
    try:
        results, warnings, exact = verify(args.run_dir, mission_file=args.mission, protocol=args.protocol,
                                          tolerance=args.tolerance, vehicle=args.vehicle, peer_wait=args.peer_wait)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    tol_value = REALTIME_TOLERANCE if args.tolerance is None else args.tolerance
    tol = "exact (lockstep)" if exact else f"tolerance {tol_value:g} on q and thrust"
    print(f"verify {args.run_dir}: {tol}")
    for r in results:
        print(r.line(exact))
        for n in r.notes:
            print(f"  note: {n}")
    ok = all(r.divergence is None for r in results)
    print("verify: OK" if ok else "verify: FAILED")
    return 0 if ok else 1


def add_verify_parser(sub: argparse._SubParsersAction) -> None:
    """Register `verify`."""
    v = sub.add_parser("verify", help="re-run each companion's control core on its logs; compare the setpoints")
    v.add_argument("run_dir", type=Path)
    v.add_argument("--mission", type=Path, help="mission TOML (default: RUN_DIR/mission.toml)")
    v.add_argument("--protocol", choices=["auto", "on", "off"], default="auto",
                   help="auto: metrics.json's protocol, else the mission's")
    v.add_argument("--tolerance", type=float,
                   help=f"compare q and thrust within this (default: exact in lockstep, {REALTIME_TOLERANCE:g} "
                        "otherwise)")
    v.add_argument("--vehicle", type=int, help="only this vehicle id")
    v.add_argument("--peer-wait", choices=["auto", "on", "off"], default="auto",
                   help="the companions' lockstep same-tick peer wait (auto: the mission's)")
    v.set_defaults(func=cmd_verify)
