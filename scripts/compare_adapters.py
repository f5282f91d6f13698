#!/usr/bin/env python3
"""Compares two LoRA adapters written by scripts/train_lm.py: are two training
runs on the same examples the same result?

Prints, for the tensors (the LoRA factors, f16), how many are bit-identical
and the largest absolute difference, and which `drivetune.*` metadata keys
differ (the run's time and peak memory always may). Exits 0 when every tensor
is bit-identical, 1 when some differ, 2 when the two do not hold the same
tensors or were trained on different examples.

    PYTHONPATH=target/pylib /usr/bin/python3 scripts/compare_adapters.py A.gguf B.gguf
"""

import sys

import gguf
import numpy as np

# What a rerun may change without being a different result.
RUN_FACTS = {"drivetune.train_seconds", "drivetune.peak_rss_mb"}


def fields(reader):
    out = {}
    for name, f in reader.fields.items():
        if name.startswith("drivetune."):
            out[name] = bytes(f.parts[f.data[0]]).decode()
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    a, b = (gguf.GGUFReader(p) for p in sys.argv[1:])
    ta = {t.name: np.asarray(t.data) for t in a.tensors}
    tb = {t.name: np.asarray(t.data) for t in b.tensors}
    fa, fb = fields(a), fields(b)
    differing = sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))
    for k in differing:
        note = " (a fact of the run)" if k in RUN_FACTS else ""
        print(f"metadata {k}: {fa.get(k)!r} vs {fb.get(k)!r}{note}")
    if ta.keys() != tb.keys():
        print(f"the tensors differ: {sorted(ta.keys() ^ tb.keys())[:5]} …")
        sys.exit(2)
    if fa.get("drivetune.examples_sha256") != fb.get("drivetune.examples_sha256"):
        print("trained on different examples: not a rerun")
        sys.exit(2)
    identical, worst, worst_name, scale = 0, 0.0, "", 0.0
    for name in sorted(ta):
        x, y = ta[name].astype(np.float64), tb[name].astype(np.float64)
        if x.shape != y.shape:
            print(f"{name}: shape {x.shape} vs {y.shape}")
            sys.exit(2)
        if np.array_equal(ta[name].view(np.uint8), tb[name].view(np.uint8)):
            identical += 1
        d = float(np.max(np.abs(x - y))) if x.size else 0.0
        scale = max(scale, float(np.max(np.abs(x))) if x.size else 0.0)
        if d > worst:
            worst, worst_name = d, name
    print(
        f"{identical} of {len(ta)} tensors bit-identical; largest difference {worst:.3g}"
        + (f" in {worst_name}" if worst_name else "")
        + f" (largest value {scale:.3g})"
    )
    sys.exit(0 if identical == len(ta) else 1)


if __name__ == "__main__":
    main()
