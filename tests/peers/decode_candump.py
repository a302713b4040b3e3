#!/usr/bin/env python3
"""Independent peer: decode a `candump -L` log with cantools and the project's DBC.

Usage: decode_candump.py torus.dbc candump.log
Prints one line per message name with its count and the last decoded signals; exits non-zero
if nothing of ours could be decoded.
"""
import sys
from collections import Counter

import cantools

db = cantools.database.load_file(sys.argv[1])
counts = Counter()
last = {}
errors = 0
with open(sys.argv[2]) as f:
    for line in f:
        # "(1700000000.000000) vcan0 046#10270000050000"
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        ident, data = parts[2].split("#", 1)
        if data.startswith("R"):
            continue
        try:
            msg = db.get_message_by_frame_id(int(ident, 16))
            decoded = msg.decode(bytes.fromhex(data))
        except (KeyError, ValueError, cantools.database.errors.DecodeError):
            errors += 1
            continue
        counts[msg.name] += 1
        last[msg.name] = decoded
for name, n in sorted(counts.items()):
    print(f"{name}: {n} frames, last {last[name]}")
print(f"undecodable: {errors}")
sys.exit(0 if counts else 1)
