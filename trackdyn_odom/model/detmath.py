"""exp, sin, cos and tanh from IEEE additions, multiplications and divisions only: the same bits
on every x86-64 CPU.

The C library's ``exp``, ``sin``, ``cos`` and ``tanh`` (glibc, which numba's ``math.*`` and
CPython's ``math`` module call) choose at load time between an FMA build and a plain one by the
CPU they run on, and the two differ in the last bit for about one argument in 1 500 (measured
here with ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA``). The model's integrator and the
calibration's flat valleys turn such bits into different trajectories and fitted parameters on
different machines, so the kernels use these instead. sin, cos and tanh are fdlibm's
algorithms (Sun, 1993; as in musl): the same polynomials and argument reductions, below 1 ulp
of error. exp is table-driven (2**(j/128) and a degree-5 polynomial, as ARM's optimized-routines
and recent glibc build theirs; the table is computed here in decimal arithmetic): below 0.51 ulp
for a normal result, without a division, and branch-free in :func:`exp_fast` so that LLVM
vectorises the loops that call it. Every operation is written out so that, numba compiling
without ``fastmath`` (no FMA contraction, no reassociation), the result does not depend on the
CPU, its vector width or the compiler target (test/test_determinism.py).

Each is an ``@njit`` function, callable from Python and from the kernels.
"""
from __future__ import annotations

import math
import struct
from decimal import Decimal, localcontext

import numpy as np
from llvmlite import ir

from . import _numba_cache  # noqa: F401  (must precede the @njit(cache=True) decorators)
from numba import njit, types
from numba.extending import intrinsic

# exp: a table of 2**(j/N) and a short polynomial (the design of ARM's optimized-routines exp,
# which recent glibc uses too; table and coefficients computed here). x = k ln2/N + r with
# |r| <= ln2/(2N), e**x = 2**(k >> 7) * 2**(j/N) * e**r, j = k mod N.
_EXP_BITS = 7
_EXP_N = 1 << _EXP_BITS
_INV_LN2N = float(Decimal(_EXP_N) / Decimal(2).ln())          # N / ln 2, rounded once
_SHIFT = 6755399441055744.0          # 1.5 * 2**52: x + _SHIFT - _SHIFT rounds x to an integer


def _split_ln2n() -> tuple[float, float]:
    """ln2/N as hi + lo, hi with 35 significant bits: k * hi is exact for |k| < 2**18 (all k
    of a finite non-overflowing result), and x - k*hi exact (Sterbenz)."""
    exact = Decimal(2).ln() / _EXP_N
    m, e = math.frexp(float(exact))
    hi = math.ldexp(float(int(m * 2 ** 35)), e - 35)
    return hi, float(exact - Decimal(hi))


def _exp_table() -> tuple[np.ndarray, np.ndarray]:
    """2**(j/N) ~= H_j (1 + T_j), j < N: the bits of H_j (exponent field 0 for 2**0) and T_j,
    in 40-digit decimal arithmetic (software: the same table everywhere)."""
    hbits = np.empty(_EXP_N, dtype=np.int64)
    tail = np.empty(_EXP_N)
    for j in range(_EXP_N):
        exact = Decimal(2) ** (Decimal(j) / _EXP_N)
        h = float(exact)
        hbits[j] = struct.unpack("<q", struct.pack("<d", h))[0]
        tail[j] = float((exact - Decimal(h)) / Decimal(h))
    return hbits, tail


with localcontext() as _ctx:
    _ctx.prec = 40
    _LN2N_HI, _LN2N_LO = _split_ln2n()
    _EXP_HBITS, _EXP_TAIL = _exp_table()
# e**r - 1 ~= r + r**2/2 + r**3/6 + r**4/24 + r**5/120: Taylor's terms leave r**6/720 < 2**-60
# relative at |r| <= ln2/256, below 0.003 ulp
_E3 = 1.0 / 6.0
_E4 = 1.0 / 24.0
_E5 = 1.0 / 120.0
_EXP_OVER = 7.09782712893383973096e+02   # above: inf (e**x at it is finite)
_EXP_UNDER = -7.45133219101941108420e+02  # below: 0
_EXP_FAST = 700.0    # |x| up to: s and s*t normal (s*t rounded in full precision)
_EXP_MASK = _EXP_N - 1

# sin, cos (fdlibm k_sin.c, k_cos.c; the reduction of musl's __rem_pio2, medium branch)
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11
_TOINT = 6755399441055744.0              # 1.5 * 2**52: x + _TOINT - _TOINT rounds x to an integer
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00     # first 33 bits of pi/2: n * _PIO2_1 exact, |n| < 2**20
_PIO2_1T = 6.07710050650619224932e-11
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
#: beyond this |x| [rad] the three-part reduction is not exact any more (fdlibm: 2**20 pi/2);
#: larger angles are first brought below it by an exact fmod with 2 pi rounded to a double,
#: which costs accuracy (not determinism) at headings no drive reaches (1.6e6 rad)
_REDUCE_MAX = 1.647099e6
_TWO_PI = 6.283185307179586


@intrinsic
def _bits(typingctx, x):
    """The IEEE bits of a float64 as an int64 (a reinterpretation, no conversion)."""
    if x != types.float64:
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _from_bits(typingctx, b):
    """The float64 whose IEEE bits are the int64 b."""
    if b != types.int64:
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


_SHIFT_BITS = struct.unpack("<q", struct.pack("<d", _SHIFT))[0]


@njit(cache=True, error_model="numpy", inline="always")
def _exp_parts(x: float) -> tuple[int, float]:
    """(k, t) with e**x = 2**(k/N) (1 + t) for |x| <= 745.2: k = round(x N/ln 2) and
    t = (1 + T_j) e**r - 1 without its product term (below 2**-60 relative)."""
    z = x * _INV_LN2N + _SHIFT
    kd = z - _SHIFT                      # the nearest integer to x N/ln 2, exact
    k = _bits(z) - _SHIFT_BITS  # type: ignore[call-arg]   # the same integer (z's bits)
    r = (x - kd * _LN2N_HI) - kd * _LN2N_LO
    r2 = r * r
    p = r + r2 * (0.5 + r * _E3) + (r2 * r2) * (_E4 + r * _E5)
    return k, _EXP_TAIL[k & _EXP_MASK] + p


@njit(cache=True, error_model="numpy", inline="always")
def exp_fast(x: float) -> float:
    """e**x for |x| <= 700, as :func:`exp` bit for bit; branch-free, for
    loops that LLVM vectorises (the caller keeps the argument in range)."""
    k, t = _exp_parts(x)
    s: float = _from_bits(  # type: ignore[call-arg]
        _EXP_HBITS[k & _EXP_MASK] + ((k >> _EXP_BITS) << 52))
    return s + s * t


@njit(cache=True, error_model="numpy")
def exp(x: float) -> float:
    """e**x, below 0.52 ulp of error for a normal result (1 ulp for a subnormal one); inf above
    709.78, 0 below -745.13, NaN for NaN."""
    if abs(x) <= _EXP_FAST:
        return exp_fast(x)
    if not x <= _EXP_OVER:
        return x if x != x else math.inf
    if x < _EXP_UNDER:
        return 0.0
    k, t = _exp_parts(x)
    # the scale in two exact factors: 2**e alone would leave the normal range
    e = k >> _EXP_BITS
    e2 = 100 if e > 0 else -100
    s: float = _from_bits(_EXP_HBITS[k & _EXP_MASK] + ((e - e2) << 52))  # type: ignore
    scale: float = _from_bits((1023 + e2) << 52)
    return (s + s * t) * scale          # rounds once more if the result is subnormal


@njit(cache=True, error_model="numpy", inline="always")
def _ksin(x: float, y: float) -> float:
    """sin(x + y) for |x + y| <= pi/4, y the tail of the reduced argument."""
    z = x * x
    v = z * x
    r = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


@njit(cache=True, error_model="numpy", inline="always")
def _kcos(x: float, y: float) -> float:
    """cos(x + y) for |x + y| <= pi/4."""
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


@njit(cache=True, error_model="numpy", inline="always")
def _reduce(ax: float) -> tuple[int, float, float]:
    """ax >= 0 as n pi/2 + (y0 + y1), |y0 + y1| <= pi/4: (n mod 4, y0, y1)."""
    if ax > _REDUCE_MAX:
        ax = ax % _TWO_PI     # an exact remainder (fmod; see _REDUCE_MAX)
    fn = (ax * _INV_PIO2 + _TOINT) - _TOINT
    n = int(fn)
    r = ax - fn * _PIO2_1
    w = fn * _PIO2_1T
    # the second and third terms of pi/2 always (fdlibm only where cancellation needs them)
    t = r
    w = fn * _PIO2_2
    r = t - w
    w = fn * _PIO2_2T - ((t - r) - w)
    t = r
    w = fn * _PIO2_3
    r = t - w
    w = fn * _PIO2_3T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    return n & 3, y0, y1


@njit(cache=True, error_model="numpy")
def sin(x: float) -> float:
    """sin(x), below 1 ulp of error for |x| < 1.6e6; odd bit for bit; NaN for inf or NaN."""
    if x == 0.0:
        return x                        # keeps the sign of zero
    if not abs(x) < math.inf:
        return x - x
    n, y0, y1 = _reduce(abs(x))
    if n == 0:
        s = _ksin(y0, y1)
    elif n == 1:
        s = _kcos(y0, y1)
    elif n == 2:
        s = -_ksin(y0, y1)
    else:
        s = -_kcos(y0, y1)
    return -s if x < 0.0 else s


@njit(cache=True, error_model="numpy")
def cos(x: float) -> float:
    """cos(x), below 1 ulp of error for |x| < 1.6e6; even bit for bit; NaN for inf or NaN."""
    if not abs(x) < math.inf:
        return x - x
    n, y0, y1 = _reduce(abs(x))
    if n == 0:
        return _kcos(y0, y1)
    if n == 1:
        return -_ksin(y0, y1)
    if n == 2:
        return -_kcos(y0, y1)
    return _ksin(y0, y1)


@njit(cache=True, error_model="numpy")
def _expm1_small(x: float) -> float:
    """e**x - 1 for |x| <= 1.2 without cancellation: 2 sinh(x/2) e**(x/2), with sinh's Taylor
    series (|x/2| <= 0.6: terms to x**17 leave < 1e-17 relative)."""
    h = 0.5 * x
    z = h * h
    s = h * (1.0 + z * (1.0 / 6.0 + z * (1.0 / 120.0 + z * (1.0 / 5040.0 + z * (
        1.0 / 362880.0 + z * (1.0 / 39916800.0 + z * (1.0 / 6227020800.0 + z * (
            1.0 / 1307674368000.0 + z * (1.0 / 355687428096000.0)))))))))
    return 2.0 * s * exp(h)


@njit(cache=True, error_model="numpy")
def tanh(x: float) -> float:
    """tanh(x), within 4 ulp of glibc's; odd bit for bit; NaN for NaN."""
    if x != x or x == 0.0:
        return x
    ax = abs(x)
    if ax > 22.0:
        t = 1.0
    elif ax > 0.55:
        t = 1.0 - 2.0 / (exp(2.0 * ax) + 1.0)
    elif ax < 3.7252902984e-09:
        t = ax
    else:
        e = _expm1_small(2.0 * ax)
        t = e / (e + 2.0)
    return -t if x < 0.0 else t


@njit(cache=True, error_model="numpy")
def cos_sin(x):
    """(cos, sin) of every element of a float64 array (1-D) by :func:`cos` and :func:`sin`: the
    array form of numpy's ``np.cos``/``np.sin``, whose SIMD loops differ by CPU."""
    c = np.empty(x.size)
    s = np.empty(x.size)
    for i in range(x.size):
        c[i] = cos(x[i])
        s[i] = sin(x[i])
    return c, s


@njit(cache=True, error_model="numpy")
def inv_cbrt(x: float) -> float:
    """x**(-1/3) for a finite x > 0, within 1 ulp: the step-size controller's factor without
    the C library's ``pow`` (which has an FMA build too). x = m 2**(3q) with m in [0.5, 4) by
    exact scaling, a cubic first guess (3 % off) and five Newton steps (the error squares)."""
    m, e = math.frexp(x)            # x = m 2**e, m in [0.5, 1): exact
    q = e // 3
    m = math.ldexp(m, e - 3 * q)    # m in [0.5, 4): exact
    y = 1.51182824 + m * (-0.6799787 + m * (0.20310223 + m * -0.02228796))
    for _ in range(5):
        y = y + y * ((1.0 - m * (y * y * y)) * (1.0 / 3.0))   # correction form: less rounding
    return math.ldexp(y, -q)
