"""The command line's maths pinned to the same bits on every x86-64.

The libraries under numpy and scipy choose their code by the CPU they load on: glibc's libm an
FMA build of exp, log, sin, cos, atan2, pow (numpy's float64 loops and Python's math call it),
OpenBLAS a kernel per CPU family (dot, @, lstsq, SVD, hence scipy's least_squares), and numpy
SIMD loops (tanh). Each rounds differently, and the fits' flat valleys turned those last bits
into different fitted parameters and figures on different machines. The command line pins all
three to their baseline code, which every x86-64 runs, so the same command prints the same
figures everywhere (the model kernels do not need it: they use model/detmath.py). The settings
take effect only when the libraries load, so the command starts its process again with them
when they are missing (:func:`reexec_pinned`); TRACKDYN_ODOM_NATIVE_MATH=1 keeps the CPU's own
code.
"""
from __future__ import annotations

import os
import sys

PINNED_MATH_ENV = {
    "OPENBLAS_CORETYPE": "Prescott",
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4",
}
PINNED_GLIBC_TUNABLE = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4,-AVX512F"


def pinned_math_env(environ: dict[str, str]) -> dict[str, str] | None:
    """The environment with the CPU dispatch of libm, OpenBLAS and numpy pinned, or None where
    ``environ`` has it already (or asks for the native code, or this is no x86-64 Linux)."""
    import platform

    if (environ.get("TRACKDYN_ODOM_NATIVE_MATH") == "1" or not sys.platform.startswith("linux")
            or platform.machine().lower() not in ("x86_64", "amd64")):
        return None
    env = dict(environ)
    env.update(PINNED_MATH_ENV)
    tunables = env.get("GLIBC_TUNABLES", "")
    if PINNED_GLIBC_TUNABLE not in tunables.split(":"):
        # appended: the last setting of a tunable wins, the user's other tunables stay
        env["GLIBC_TUNABLES"] = f"{tunables}:{PINNED_GLIBC_TUNABLE}" if tunables \
            else PINNED_GLIBC_TUNABLE
    return None if env == dict(environ) else env


def reexec_pinned() -> None:
    """Start this process again with the pinned maths where its environment lacks them (does
    not return then); otherwise return at once."""
    env = pinned_math_env(dict(os.environ))
    if env is not None:
        # the same command again, with the pinned maths (see PINNED_MATH_ENV)
        sys.stdout.flush()
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
