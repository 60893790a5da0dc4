#!/usr/bin/env python3
"""Decodes a candump log with a DBC using cantools; one JSON object per
frame on stdout: {"t", "id", "name", "signals"}. Used by vrb-can's tests to
check the project's logs against an independent decoder."""
import json
import sys

import cantools


def main() -> int:
    if len(sys.argv) != 3:
        print("usage: can_decode.py FILE.dbc FILE.log", file=sys.stderr)
        return 2
    db = cantools.database.load_file(sys.argv[1])
    with open(sys.argv[2]) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                stamp, _iface, body = line.split()
                ident, data = body.split("#")
                frame_id = int(ident, 16)
                payload = bytes.fromhex(data)
                msg = db.get_message_by_frame_id(frame_id)
                signals = msg.decode(payload, decode_choices=True) if msg.signals else {}
            except Exception as e:  # name the line, then fail
                print(f"{sys.argv[2]}:{n}: {e}: {line!r}", file=sys.stderr)
                return 1
            print(json.dumps({"t": float(stamp.strip("()")), "id": frame_id, "name": msg.name,
                              "signals": {k: (str(v) if not isinstance(v, (int, float)) else v)
                                          for k, v in signals.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
