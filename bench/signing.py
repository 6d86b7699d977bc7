"""Frames rejected by signing: a signed simulator is sent unsigned, wrongly signed and replayed commands, plus
genuine ones; prints what it accepted and what it dropped, by reason (from its exit summary).

Run: .venv/bin/python bench/signing.py [--n 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from companion.link.codec import Codec
from companion.link.keys import keygen, load_key
from companion.link.signing import wall_stamp


def signed(key: bytes, stamp: int, factory) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, stamp
    return bytes(factory(mav).pack(mav))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        key_file = keygen(Path(d) / "key")
        key = load_key(key_file)
        mission = Path(d) / "m.toml"
        mission.write_text(f'[security]\nkey_file = "{key_file}"\n[clock]\nmode = "realtime"\n'
                           '[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\naltitude_m = 1.0\n')
        ports = Path(d) / "p.json"
        sim = subprocess.Popen([sys.executable, "-m", "mission.cli", "sitl", "--mission", str(mission),
                                "--ports-file", str(ports)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
        while not ports.exists():
            time.sleep(0.05)
        port = json.loads(ports.read_text())["vehicles"][0]["port"]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)  # replies burst: do not drop them here
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.05)
        req = lambda m: m.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # noqa: E731  REQUEST_MESSAGE
        gcs = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        genuine = [signed(key, wall_stamp(time.time()) + i, req) for i in range(a.n)]
        kinds = {
            "unsigned": [bytes(req(gcs).pack(gcs)) for _ in range(a.n)],
            "wrong key": [signed(os.urandom(32), wall_stamp(time.time()) + i, req) for i in range(a.n)],
            "forged far-future stamp": [signed(os.urandom(32), wall_stamp(time.time()) + 10**12 + i, req)
                                        for i in range(a.n)],
            "genuine": genuine,
            "replayed genuine": genuine,
        }
        acks = {}
        codec = Codec(255, 0)
        for name, frames in kinds.items():
            n_ack = 0
            for f in frames:
                s.sendto(f, ("127.0.0.1", port))
                time.sleep(0.0002)
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                try:
                    data = s.recv(65535)
                except TimeoutError:
                    continue
                n_ack += sum(m.get_type() == "COMMAND_ACK" for m in codec.parse(data))
            acks[name] = n_ack
        sim.send_signal(signal.SIGTERM)
        _, err = sim.communicate(timeout=10)
    print(f"{a.n} frames of each kind sent to a signed simulator:")
    for name, n in acks.items():
        print(f"  {name:>24}: {n} acknowledged")
    print("simulator's own count:", [ln for ln in err.splitlines() if "dropped" in ln][0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
