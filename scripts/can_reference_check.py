#!/usr/bin/env python3
"""Cross-checks drivetune's DBC codec against cantools (and its candump logs
against python-can's reader), over random in-range signal values.

usage: can_reference_check.py DRIVETUNE_BINARY DBC_FILE [N_PER_MESSAGE]
Exits non-zero with a message on the first disagreement."""
import json
import random
import subprocess
import sys
import tempfile

import can  # python-can
import cantools

binary, dbc_path = sys.argv[1], sys.argv[2]
n = int(sys.argv[3]) if len(sys.argv) > 3 else 200
db = cantools.database.load_file(dbc_path)
rng = random.Random(20251212)


def random_values(msg):
    values = {}
    for s in msg.signals:
        lo = s.minimum if s.minimum is not None else -(2 ** (s.length - 1)) * s.scale + s.offset
        hi = s.maximum if s.maximum is not None else (2 ** s.length - 1) * s.scale + s.offset
        raw_lo = -(2 ** (s.length - 1)) if s.is_signed else 0
        raw_hi = 2 ** (s.length - 1) - 1 if s.is_signed else 2 ** s.length - 1
        # A raw value whose physical value lies inside [min, max].
        while True:
            raw = rng.randint(raw_lo, raw_hi)
            phys = raw * s.scale + s.offset
            if lo - 1e-9 <= phys <= hi + 1e-9:
                break
        values[s.name] = round(phys, 10)
    return values


cases = [(m, random_values(m)) for m in db.messages for _ in range(n)]

# 1. cantools encodes, drivetune decodes.
lines = []
for m, values in cases:
    data = m.encode(values, scaling=True, strict=False)
    lines.append(f"(0.000000) can0 {m.frame_id:03X}#{data.hex().upper()}")
out = subprocess.run([binary, "can", "decode", "--dbc", dbc_path], input="\n".join(lines) + "\n",
                     capture_output=True, text=True, check=True).stdout.splitlines()
assert len(out) == len(cases), f"{len(out)} decoded lines for {len(cases)} frames"
for (m, values), line in zip(cases, out):
    got = json.loads(line)
    assert got.get("message") == m.name, f"{line}"
    for s in m.signals:
        if abs(got["signals"][s.name] - values[s.name]) > abs(s.scale) * 1e-6:
            sys.exit(f"decode mismatch {m.name}.{s.name}: cantools {values[s.name]} drivetune {got['signals'][s.name]}")

# 2. drivetune encodes, bytes must equal cantools' bytes (bit-exact), and cantools decodes them.
requests = "\n".join(json.dumps({"message": m.name, "signals": values}) for m, values in cases) + "\n"
ours = subprocess.run([binary, "can", "encode", "--dbc", dbc_path], input=requests,
                      capture_output=True, text=True, check=True).stdout.splitlines()
assert len(ours) == len(cases)
for (m, values), ref_line, our_line in zip(cases, lines, ours):
    ref_body, our_body = ref_line.split()[-1], our_line.split()[-1]
    if ref_body != our_body:
        sys.exit(f"encode mismatch {m.name} {values}: cantools {ref_body} drivetune {our_body}")
    data = bytes.fromhex(our_body.split("#")[1])
    decoded = m.decode(data, decode_choices=False)
    for s in m.signals:
        if abs(decoded[s.name] - values[s.name]) > abs(s.scale) * 1e-6:
            sys.exit(f"cantools decode mismatch {m.name}.{s.name}")

# 3. python-can reads our candump log.
with tempfile.NamedTemporaryFile("w", suffix=".log", delete=False) as f:
    f.write("\n".join(ours) + "\n")
    path = f.name
frames = list(can.CanutilsLogReader(path))
assert len(frames) == len(cases), f"python-can read {len(frames)} of {len(cases)} frames"
for (m, _), msg, line in zip(cases, frames, ours):
    assert msg.arbitration_id == m.frame_id and msg.data.hex().upper() == line.split("#")[1], line

print(f"cantools/python-can agree with drivetune on {len(cases)} frames of {len(db.messages)} messages")
