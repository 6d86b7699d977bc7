"""MAVLink wire layer over pymavlink's generated common-dialect codec: framing, counters, tlogs.

I/O-free: endpoints hand it bytes and get messages back (and the reverse). Shared with `simlink`.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
