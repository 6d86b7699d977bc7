"""`rendezvous keygen FILE`: a new 32-byte MAVLink signing key, mode 600, never over an existing file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register `keygen`."""
    k = sub.add_parser("keygen", help="write a new 32-byte MAVLink signing key (mode 600)")
    k.add_argument("path", type=Path)
    k.set_defaults(func=cmd_keygen)


def cmd_keygen(args: argparse.Namespace) -> int:
    """`rendezvous keygen`: a new signing key, never over an existing file."""
    from companion.link.keys import keygen

    try:
        p = keygen(args.path)
    except FileExistsError:
        print(f"error: {args.path} exists; refusing to overwrite a key", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {args.path}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {p} (32-byte key, mode 600)")
    return 0
