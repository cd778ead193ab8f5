"""detmath.exp: accuracy against the exact value and the C library's, its edges, and the same
bits under a generic x86-64's code (its vectorised form exp_fast included)."""
from __future__ import annotations

import hashlib
import math
import subprocess
import sys
from decimal import Decimal, localcontext

import numpy as np
import pytest
from numba import njit

from test_determinism import OLD_CPU_ENV, REPO, _probe_env
from trackdyn_odom.model import detmath as dm


@njit(cache=False)
def _exp_array(x):
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = dm.exp(x[i])
    return out


@njit(cache=False)
def _exp_fast_array(x):
    out = np.empty(x.size)
    for i in range(x.size):       # a loop LLVM vectorises: the kernels' form
        out[i] = dm.exp_fast(x[i])
    return out


def _max_ulps_exact(x: np.ndarray) -> float:
    """Largest error of dm.exp over x in ulps of the exactly rounded result (40 digits)."""
    got = _exp_array(x)
    worst = 0.0
    with localcontext() as ctx:
        ctx.prec = 40
        for xi, yi in zip(x.tolist(), got.tolist()):
            ref = Decimal(xi).exp()
            ulp = math.ulp(float(ref))
            worst = max(worst, float(abs(Decimal(yi) - ref) / Decimal(ulp)))
    return worst


@pytest.mark.parametrize("lo, hi, tol", [
    (-708.39, 709.78, 0.51),      # every normal result
    (-1.0, 1.0, 0.51), (-0.003, 0.003, 0.51), (-40.0, 0.0, 0.51),
    (-745.13, -708.4, 1.0)])      # subnormal results: the scaling rounds a second time
def test_exp_error_in_ulps_of_the_exact_value(lo: float, hi: float, tol: float) -> None:
    """Below 0.51 ulp of the exactly rounded e**x for a normal result (measured 0.506), below
    1 ulp for a subnormal one (measured 0.75)."""
    x = np.random.default_rng(3).uniform(lo, hi, 6000)
    assert _max_ulps_exact(x) <= tol


def test_exp_within_1_ulp_of_the_c_library_on_a_dense_grid() -> None:
    """A million arguments from underflow to overflow: within 1 ulp of math.exp (itself below
    1 ulp), and exp_fast, the kernels' vectorised form, bit for bit exp where it applies."""
    x = np.linspace(-745.13, 709.78, 1_000_001)
    got = _exp_array(x)
    ref = np.array([math.exp(v) for v in x.tolist()])
    ulp = np.array([math.ulp(v) for v in ref.tolist()])
    assert np.max(np.abs(got - ref) / ulp) <= 1.0
    inner = x[np.abs(x) <= 700.0]
    assert np.array_equal(_exp_fast_array(inner), _exp_array(inner))


def test_exp_edges() -> None:
    """Overflow and underflow thresholds as the C library's, exact at 0, NaN and infinities."""
    over = 709.782712893384          # the largest x with a finite e**x
    for x in (over, math.nextafter(over, 0.0), 709.0, -708.4, -745.1332191019411,
              -745.1332191019412, -744.0, -740.0, 700.0, -700.0):
        ref = math.exp(x)
        assert abs(dm.exp(x) - ref) <= math.ulp(ref), x
        assert (dm.exp(x) == 0.0) == (ref == 0.0), x
    with pytest.raises(OverflowError):
        math.exp(math.nextafter(over, math.inf))
    assert math.isinf(dm.exp(math.nextafter(over, math.inf)))
    assert dm.exp(-745.1332191019411) == 5e-324 and dm.exp(-745.1332191019412) == 0.0
    assert dm.exp(0.0) == 1.0 and dm.exp(-0.0) == 1.0 and dm.exp(1.0) == math.e
    assert dm.exp(math.inf) == math.inf and dm.exp(-math.inf) == 0.0
    assert math.isnan(dm.exp(math.nan))
    assert dm.exp(5e-324) == 1.0 and dm.exp(-1e-300) == 1.0


_PROBE = r"""
import hashlib, sys
import numpy as np
from numba import njit
from trackdyn_odom.model import detmath as dm

@njit
def run(x):
    out = np.empty(2 * x.size)
    for i in range(x.size):
        out[i] = dm.exp(x[i])
    for i in range(x.size):
        out[x.size + i] = dm.exp_fast(min(max(x[i], -700.0), 700.0))
    return out

x = np.linspace(-746.0, 710.0, 400_001)
print(hashlib.sha256(run(x).tobytes()).hexdigest())
"""


def test_exp_same_bits_on_host_and_generic_cpu(tmp_path) -> None:
    """exp over its whole range (the subnormal and overflow branches too) and the vectorised
    exp_fast: the same bits under the host's code (AVX-512 here: 8 lanes, gathers) and a
    generic x86-64's (SSE2)."""
    digests = []
    for name, extra in (("host", {}), ("old_cpu", OLD_CPU_ENV)):
        res = subprocess.run([sys.executable, "-c", _PROBE], cwd=REPO,
                             env=_probe_env(tmp_path, name, extra), capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-2000:]
        digests.append(res.stdout.strip().splitlines()[-1])
    assert digests[0] == digests[1]
    assert len(digests[0]) == len(hashlib.sha256().hexdigest())
