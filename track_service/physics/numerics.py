"""The few special functions the Hertz shape needs, in plain Python, equal to SciPy's bit for bit.

`ellipk`, `ellipe` evaluate Cephes' rational approximations (`ellpk`, `ellpe`, as SciPy's
`scipy.special.ellipk`/`ellipe` do: parameter m = e², coefficients from Cephes) and `brentq`
takes the steps of `scipy.optimize.brentq` (Brent's method as in SciPy's C implementation by
Charles Harris), operation for operation in IEEE double precision, so the Hertz shape — and with
it every contact force — is the same bit for bit as with SciPy (tests/test_hertz.py compares them
over dense samples). Why not SciPy itself: importing scipy.optimize and scipy.special took
0.25–0.5 s of every `railcosim run` and every track-service start (measured 2026-12-13,
docs/startup.md); the Hertz shape is solved once per geometry, so speed does not matter here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

_MACHEP = 1.11022302462515654042e-16  # 2^-53, Cephes' MACHEP
_LOG4 = 1.3862943611198906188  # K(m) → log 4 − ½ log(1 − m) as m → 1

# Cephes ellpk: K(m) = P(x) − log(x) Q(x), x = 1 − m (highest power first)
_K_P = (
    1.37982864606273237150e-4,
    2.28025724005875567385e-3,
    7.97404013220415179367e-3,
    9.85821379021226008714e-3,
    6.87489687449949877925e-3,
    6.18901033637687613229e-3,
    8.79078273952743772254e-3,
    1.49380448916805252718e-2,
    3.08851465246711995998e-2,
    9.65735902811690126535e-2,
    1.38629436111989062502e0,
)
_K_Q = (
    2.94078955048598507511e-5,
    9.14184723865917226571e-4,
    5.94058303753167793257e-3,
    1.54850516649762399335e-2,
    2.39089602715924892727e-2,
    3.01204715227604046988e-2,
    3.73774314173823228969e-2,
    4.88280347570998239232e-2,
    7.03124996963957469739e-2,
    1.24999999999870820058e-1,
    4.99999999999999999821e-1,
)
# Cephes ellpe: E(m) = P(x) − log(x) x Q(x), x = 1 − m
_E_P = (
    1.53552577301013293365e-4,
    2.50888492163602060990e-3,
    8.68786816565889628429e-3,
    1.07350949056076193403e-2,
    7.77395492516787092951e-3,
    7.58395289413514708519e-3,
    1.15688436810574127319e-2,
    2.18317996015557253103e-2,
    5.68051945617860553470e-2,
    4.43147180560990850618e-1,
    1.00000000000000000299e0,
)
_E_Q = (
    3.27954898576485872656e-5,
    1.00962792679356715133e-3,
    6.50609489976927491433e-3,
    1.68862163993311317300e-2,
    2.61769742454493659583e-2,
    3.34833904888224918614e-2,
    4.27180926518931511717e-2,
    5.85936634471101055642e-2,
    9.37499997197644278445e-2,
    2.49999999999888314361e-1,
)


def _horner(x: float, coefficients: Sequence[float]) -> float:
    """Σ c_k x^(n−k), highest power first, one multiply and one add per coefficient (Cephes' polevl)."""
    acc = coefficients[0]
    for c in coefficients[1:]:
        acc = acc * x + c
    return acc


def _parameter(m: float) -> float:
    if not 0.0 <= m <= 1.0:  # NaN too
        raise ValueError(f"the parameter m = e² must be in [0, 1], got {m!r}")
    return 1.0 - m


def ellipk(m: float) -> float:
    """Complete elliptic integral of the first kind K(m), 0 ≤ m ≤ 1 (K(1) = inf)."""
    x = _parameter(m)
    if x > _MACHEP:
        return _horner(x, _K_P) - math.log(x) * _horner(x, _K_Q)
    if x == 0.0:
        return math.inf
    return _LOG4 - 0.5 * math.log(x)


def ellipe(m: float) -> float:
    """Complete elliptic integral of the second kind E(m), 0 ≤ m ≤ 1 (E(1) = 1)."""
    x = _parameter(m)
    if x == 0.0:
        return 1.0
    return _horner(x, _E_P) - math.log(x) * (x * _horner(x, _E_Q))


def brentq(f: Callable[[float], float], a: float, b: float, xtol: float, rtol: float, maxiter: int) -> float:
    """A root of f in [a, b] (f(a), f(b) of opposite signs) by Brent's method, with SciPy's
    stopping rule |step| < (xtol + rtol |x|)/2. Raises ValueError without a sign change and
    RuntimeError after `maxiter` iterations."""
    x_prev, x_cur = float(a), float(b)
    f_prev, f_cur = float(f(x_prev)), float(f(x_cur))
    if math.isnan(f_prev) or math.isnan(f_cur):
        raise ValueError("f is NaN at an end of the bracket")
    if f_prev * f_cur > 0.0:
        raise ValueError("f(a) and f(b) must have different signs")
    if f_prev == 0.0:
        return x_prev
    if f_cur == 0.0:
        return x_cur
    x_blk = f_blk = s_prev = s_cur = 0.0  # x_blk: the other end of the bracket
    for _ in range(maxiter):
        if f_prev * f_cur < 0.0:
            x_blk, f_blk = x_prev, f_prev
            s_prev = s_cur = x_cur - x_prev
        if abs(f_blk) < abs(f_cur):  # keep the better end in x_cur
            x_prev, x_cur, x_blk = x_cur, x_blk, x_cur
            f_prev, f_cur, f_blk = f_cur, f_blk, f_cur
        delta = (xtol + rtol * abs(x_cur)) / 2
        s_bis = (x_blk - x_cur) / 2
        if f_cur == 0.0 or abs(s_bis) < delta:
            return x_cur
        if abs(s_prev) > delta and abs(f_cur) < abs(f_prev):
            if x_prev == x_blk:  # secant
                s_try = -f_cur * (x_cur - x_prev) / (f_cur - f_prev)
            else:  # inverse quadratic
                d_prev = (f_prev - f_cur) / (x_prev - x_cur)
                d_blk = (f_blk - f_cur) / (x_blk - x_cur)
                s_try = -f_cur * (f_blk * d_blk - f_prev * d_prev) / (d_blk * d_prev * (f_blk - f_prev))
            if 2 * abs(s_try) < min(abs(s_prev), 3 * abs(s_bis) - delta):
                s_prev, s_cur = s_cur, s_try
            else:
                s_prev = s_cur = s_bis
        else:
            s_prev = s_cur = s_bis
        x_prev, f_prev = x_cur, f_cur
        x_cur += s_cur if abs(s_cur) > delta else (delta if s_bis > 0 else -delta)
        f_cur = float(f(x_cur))
        if math.isnan(f_cur):
            raise ValueError(f"f is NaN at {x_cur!r}")
    raise RuntimeError(f"brentq did not converge in {maxiter} iterations")
