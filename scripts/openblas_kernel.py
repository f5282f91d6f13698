"""Picks OpenBLAS's kernel by the CPU's instruction sets when OpenBLAS
cannot name the CPU itself, and makes OpenMP's idle threads sleep
(`passive_waits`). Import before numpy or torch: OpenBLAS reads
OPENBLAS_CORETYPE once, when it loads.

Why: Debian's OpenBLAS 0.3.21 does not know the Xeon model of our CI and
dev machines (a Sapphire Rapids that /proc/cpuinfo calls "Intel(R) Xeon(R)
Processor") and falls back to a generic kernel. Measured on 2 cores, a
1024x1024 f32 matmul through torch: 58 GFLOP/s as detected, 232 with the
SkylakeX kernel, 136 with Haswell's; one step of scripts/train_lm.py went
from 13.6 s to 6.8 s and its cache of the frozen blocks from 825 s to
339 s. A value already in the environment is left alone.
"""

import os


def pick():
    if "OPENBLAS_CORETYPE" in os.environ:
        return
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split() for line in f if line.startswith("flags")), [])
    except OSError:
        return
    if "avx512f" in flags and "avx512bw" in flags and "avx512vl" in flags:
        os.environ["OPENBLAS_CORETYPE"] = "SkylakeX"
    elif "avx2" in flags and "fma" in flags:
        os.environ["OPENBLAS_CORETYPE"] = "Haswell"


def passive_waits():
    """OpenBLAS (Debian's pthread build) and torch's OpenMP each keep a
    thread per core, and by default OpenMP's threads spin after every
    parallel region while OpenBLAS's threads want the same two cores: on
    session 28's machine (AMD EPYC, 2 cores) one training step of 16
    examples took 9.5 s as it was and 4.7 s with OMP_WAIT_POLICY=PASSIVE (the
    same loss to the last printed digit), 5.0 s with torch on one thread.
    libgomp reads the variable when torch loads it, so this must run
    before the import. A value already in the environment is left alone."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


pick()
passive_waits()
