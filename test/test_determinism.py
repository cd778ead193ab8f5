"""Same inputs, same bits, whatever the CPU: the kernels compiled for the host and for a generic
x86-64 (no AVX, no FMA, in numba and in the C library) give bit-identical trajectories and
covariances.

Two real processes: one as on this host (with the kernels this session compiled on it) and one
as on an old x86-64 with an empty numba cache of its own: ``NUMBA_CPU_NAME=generic`` (SSE2
code, 2-lane vectors, no FMA) and glibc's FMA and AVX builds of its maths switched off
(``GLIBC_TUNABLES``), OpenBLAS and numpy held to their oldest kernels too. With the old
``fastmath`` shear sums the trajectories differed from the first turn (in the 13th digit; the
calibration's flat valleys turned that into different fits).
"""
from __future__ import annotations

import ast
import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.model import detmath as dm

REPO = Path(__file__).resolve().parent.parent

#: an x86-64 of 2003 as far as every library that dispatches on the CPU can be told
OLD_CPU_ENV = {
    "NUMBA_CPU_NAME": "generic",
    "NUMBA_CPU_FEATURES": "",
    "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4,-AVX512F",
    "OPENBLAS_CORETYPE": "Prescott",
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4",
}

_PROBE = r"""
import hashlib, json, sys
import numpy as np
from trackdyn_odom.model import detmath as dm
from trackdyn_odom.model.covariance import PoseCovariance
from trackdyn_odom.model.models import DynamicsModel, KinematicModel
from trackdyn_odom.tools.io import paramfile

n = int(sys.argv[1])
rng = np.random.default_rng(7)
hold = rng.integers(50, 300, size=n)
ul = np.repeat(rng.uniform(-2, 2, size=n), hold)[:n]
ur = np.repeat(rng.uniform(-2, 2, size=n), hold)[:n]
p = paramfile.load(sys.argv[2])[0]
dyn = DynamicsModel(p).run(ul, ur)
kin = KinematicModel(p).run(ul, ur)
cov = PoseCovariance([0.0] * 6, [0.01, 0.01, 0, 0, 0, 0.02], 0.5, 0.01, 0.3, (0.05, 0.2), 60.0)
hist = cov.history(dyn)
x = np.linspace(-40.0, 40.0, 4001)
maths = [dm.exp(v) for v in x] + [dm.tanh(v) for v in x] + list(np.concatenate(dm.cos_sin(x)))
print(json.dumps({name: hashlib.sha256(np.ascontiguousarray(a, dtype=float).tobytes()).hexdigest()
                  for name, a in (("dynamics", dyn), ("kinematic", kin), ("covariance", hist),
                                  ("maths", np.array(maths)))}
                 | {"last_dynamics_row": [v.hex() for v in dyn[-1]]}))
"""


def _probe_env(tmp_path: Path, name: str, extra: dict[str, str],
               checkout: bool = True) -> dict[str, str]:
    """The environment of a probe process: ``extra`` on this one without its CPU settings, an
    empty numba cache of its own; ``checkout``: this checkout's package first (else the one
    this test session imports, with the session's cache when ``extra`` is empty: the host's
    kernels, already compiled on this host)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("NUMBA_", "GLIBC_TUNABLES", "OPENBLAS_", "NPY_"))}
    env.update(extra)
    if checkout or extra:
        env["TRACKDYN_ODOM_CACHE_DIR"] = str(tmp_path / f"cache_{name}")   # empty: compiles
    if checkout:
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def _run_both(tmp_path: Path, steps: int) -> tuple[dict, dict]:
    # the package this session tests, in both; the generic CPU's kernels compiled afresh, the
    # host's as this session compiled them (the same code: one cold compile, not two)
    procs = {name: subprocess.Popen([sys.executable, "-c", _PROBE, str(steps),
                                     str(REPO / "config" / "marmotte.yaml")], cwd=tmp_path,
                                    env=_probe_env(tmp_path, name, extra, checkout=False),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, extra in (("host", {}), ("old_cpu", OLD_CPU_ENV))}
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=900)
        assert proc.returncode == 0, f"{name}: {stderr[-2000:]}"
        out[name] = json.loads(stdout.strip().splitlines()[-1])
    return out["host"], out["old_cpu"]


def test_kernels_bit_identical_on_host_and_generic_cpu(tmp_path: Path) -> None:
    """Dynamics and kinematic stepping, the covariance kernel and the maths: every float64
    byte the same under the host's code (the session's kernels) and a generic x86-64's
    (compiled afresh in an empty cache)."""
    host, old = _run_both(tmp_path, 3000)
    assert host == old


def test_no_fastmath_in_the_package() -> None:
    """No numba decorator anywhere asks for fastmath (reassociation and FMA contraction make the
    bits depend on the CPU: the fast half of the check above)."""
    found = []
    for path in (REPO / "trackdyn_odom").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.keyword) and node.arg == "fastmath":
                found.append(f"{path.relative_to(REPO)}:{node.value.lineno}")
    assert not found, found


def _ulps(a: float, b: float) -> float:
    return abs(a - b) / math.ulp(b) if b != 0.0 else abs(a) / math.ulp(0.0)


@pytest.mark.parametrize("name, lo, hi, tol", [
    ("exp", -40.0, 40.0, 1.0), ("exp", -0.4, 0.4, 1.0), ("sin", -200.0, 200.0, 1.0),
    ("cos", -200.0, 200.0, 1.0), ("sin", -0.8, 0.8, 1.0), ("cos", -0.8, 0.8, 1.0),
    ("tanh", -3.0, 3.0, 4.0), ("tanh", -0.6, 0.6, 4.0)])
def test_detmath_close_to_libm(name: str, lo: float, hi: float, tol: float) -> None:
    """Within a few ulp of the C library's (which is below 1 ulp), over the ranges the model
    uses, and exactly odd or even."""
    mine, ref = getattr(dm, name), getattr(math, name)
    for x in np.random.default_rng(5).uniform(lo, hi, 3000):
        x = float(x)
        assert _ulps(mine(x), ref(x)) <= tol, x
        if name != "exp":
            assert mine(-x) == (mine(x) if name == "cos" else -mine(x))


def test_detmath_special_values() -> None:
    for x in (1e-12, 0.5, 1.0, 3.0, 1e3):
        assert _ulps(dm.inv_cbrt(x), 1.0 / float(np.cbrt(x))) <= 1.0, x
    assert dm.inv_cbrt(8.0) == 0.5 and dm.inv_cbrt(0.125) == 2.0
    assert dm.exp(0.0) == 1.0 and dm.exp(-800.0) == 0.0 and dm.exp(710.0) == math.inf
    # fdlibm's e is 1 ulp above the double nearest e (as Java's StrictMath.exp(1) is)
    assert _ulps(dm.exp(1.0), math.e) <= 1.0 and math.isnan(dm.exp(math.nan))
    assert 0.0 < dm.exp(-745.0) < 1e-323                              # subnormal, not 0
    assert struct.pack("<d", dm.sin(-0.0)) == struct.pack("<d", -0.0)  # sign of zero kept
    assert struct.pack("<d", dm.tanh(-0.0)) == struct.pack("<d", -0.0)
    assert dm.cos(0.0) == 1.0 and dm.tanh(30.0) == 1.0 and dm.tanh(-30.0) == -1.0
    for f in (dm.sin, dm.cos):
        assert math.isnan(f(math.inf)) and math.isnan(f(math.nan))
    # headings beyond the exact reduction stay finite and bounded (accuracy is lost there)
    assert abs(dm.sin(1e7)) <= 1.0 and abs(dm.cos(-1e300)) <= 1.0
    c, s = dm.cos_sin(np.array([0.0, 1.0, -2.0]))
    assert list(c) == [dm.cos(0.0), dm.cos(1.0), dm.cos(-2.0)]
    assert list(s) == [dm.sin(0.0), dm.sin(1.0), dm.sin(-2.0)]


_LIBRARY_PROBE = r"""
import hashlib, os, sys
if os.environ.get("OPENBLAS_CORETYPE") != "Prescott":   # first pass: as the command line starts
    sys.argv = ["trackdyn-odom", "--help"]
    from trackdyn_odom.cli import main
    main()                      # starts this script again with the pinned maths
import numpy as np
from scipy.optimize import least_squares
rng = np.random.default_rng(3)
x = rng.uniform(-10, 10, 20001)
a = rng.normal(size=(300, 5))
b = rng.normal(size=300)
fit = least_squares(lambda p: a @ p - b + 0.1 * np.sin(p).sum(), np.ones(5)).x
parts = [np.sin(x), np.exp(x), np.arctan2(x, x[::-1]), np.tanh(x), a.T @ a,
         np.linalg.lstsq(a, b, rcond=None)[0], fit]
print(hashlib.sha256(b"".join(np.ascontiguousarray(p).tobytes() for p in parts)).hexdigest())
"""


def test_command_line_pins_the_libraries_maths() -> None:
    """The command line's process computes numpy's libm loops (sin, exp, arctan2), OpenBLAS (@,
    lstsq, least_squares) and numpy's SIMD tanh with the same bits on the host as on a generic
    x86-64: the fits and metrics of ``evaluate``/``calibrate`` run on them. Without the pin,
    every one of them differs between the two here."""
    out = {}
    for name, extra in (("host", {}), ("old_cpu", OLD_CPU_ENV)):
        env = {k: v for k, v in os.environ.items()
               if not k.startswith(("NUMBA_", "GLIBC_TUNABLES", "OPENBLAS_", "NPY_",
                                    "TRACKDYN_ODOM_NATIVE"))}
        env.update(extra)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
        res = subprocess.run([sys.executable, "-c", _LIBRARY_PROBE], env=env, cwd=REPO,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        out[name] = res.stdout.strip().splitlines()[-1]
    assert out["host"] == out["old_cpu"]


def test_pinned_env_keeps_other_tunables_and_is_stable() -> None:
    from trackdyn_odom.cli import PINNED_GLIBC_TUNABLE, pinned_math_env

    env = pinned_math_env({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2", "PATH": "/bin"})
    assert env is not None and env["PATH"] == "/bin"
    assert env["GLIBC_TUNABLES"] == f"glibc.malloc.arena_max=2:{PINNED_GLIBC_TUNABLE}"
    assert pinned_math_env(env) is None                      # pinned once: no second start
    assert pinned_math_env({"TRACKDYN_ODOM_NATIVE_MATH": "1"}) is None
