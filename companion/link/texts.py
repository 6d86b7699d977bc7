"""STATUSTEXT texts our processes announce and our log readers look for, in one place: the bounded lockstep
waits that fired (a run with any is not the reproducible run; mission.metrics counts them). Sent at DEBUG
severity: not phase changes."""

LOCKSTEP_TIMEOUT_TEXT = "lockstep timeout"  # the simulator stepped without a vehicle's setpoint ("... t=12.340")
PEER_WAIT_TIMEOUT_TEXT = "peer wait timeout"  # a companion stopped waiting for its peers' distances ("v1 ... 2")
