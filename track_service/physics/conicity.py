"""Equivalent conicity of a rolling-radius-difference function Δr(y) (EN 15302:2008+A1:2010).

One implementation, on arrays: the contact-geometry table's `equivalent_conicity` calls it with its
own Δr(y); the EN 15302 Annex E reference functions are fed to it directly (tests). Method and
validation: docs/contact.md, sections "Equivalent conicity" and "Equivalent conicity against EN
15302 Annex E (2026-12-18)".

Conventions: y the wheelset's lateral displacement (m), Δr = r_L − r_R (m) rising through zero
at the centre (y towards the left wheel; the mirrored convention y → −y, Δr → −Δr gives the same
conicity). The amplitude is half the peak-to-peak lateral motion, (y_max − y_min)/2: with it the
asymmetric Annex E cases E5–E9 are met to 0.13 of Annex F's tolerance, with y_max − y0 (the
earlier choice) they are missed by up to 3.6 times it (docs/contact.md).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from track_service.physics.numerics import brentq


@cache
def _gauss() -> tuple[np.ndarray, np.ndarray]:
    """400-point Gauss–Legendre nodes and weights on [−1, 1] (built on first use: ~1 s)."""
    return np.polynomial.legendre.leggauss(400)


def _primitive(y: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """Nodes of S(y) = ∫ Δr dy of the piecewise-linear Δr (exact for it), up to a constant."""
    steps = 0.5 * (dr[1:] + dr[:-1]) * np.diff(y)
    return np.concatenate(([0.0], np.cumsum(steps)))


def _S_at(y: np.ndarray, S: np.ndarray, dr: np.ndarray, x: np.ndarray) -> np.ndarray:
    """S between its nodes: the exact quadratic of the piecewise-linear Δr."""
    i = np.clip(np.searchsorted(y, x, side="right") - 1, 0, len(y) - 2)
    h = x - y[i]
    slope = (dr[i + 1] - dr[i]) / (y[i + 1] - y[i])
    return S[i] + dr[i] * h + 0.5 * slope * h * h


def _centre(y: np.ndarray, dr: np.ndarray) -> tuple[float, float]:
    """(y_a, y_b): where Δr rises through zero nearest y = 0, widened over a run of exact zeros
    (a dead band, e.g. a cylindrical tread: EN 15302 Annex E case E4); y_a = y_b otherwise."""
    crossings = np.flatnonzero((dr[:-1] <= 0.0) & (dr[1:] > 0.0))
    if crossings.size == 0:
        raise ValueError("Δr(y) never rises through zero: no centred kinematic motion")
    k = int(crossings[np.argmin(np.abs(y[crossings]))])
    if dr[k] < 0.0:
        y0 = float(y[k] - dr[k] * (y[k + 1] - y[k]) / (dr[k + 1] - dr[k]))
        return y0, y0
    j = k
    while j > 0 and dr[j - 1] == 0.0:
        j -= 1
    return float(y[j]), float(y[k])


def _with_node(y: np.ndarray, dr: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
    """The same piecewise-linear Δr with a node inserted at `at` (no change of the function)."""
    if np.any(y == at):
        return y, dr
    i = int(np.searchsorted(y, at))
    return np.insert(y, i, at), np.insert(dr, i, np.interp(at, y, dr))


def _outward_crossing(y: np.ndarray, S: np.ndarray, dr: np.ndarray, start: int, level: float) -> float:
    """The first y ≥ y[start] where S reaches `level` (S[start] ≤ level), from the quadratic of
    its segment; NaN if S stays below it up to the end of the table."""
    above = np.flatnonzero(S[start + 1 :] >= level)
    if above.size == 0:
        return float("nan")
    j = start + 1 + int(above[0])  # S[j−1] < level ≤ S[j] (or the start): one root in the segment
    i = j - 1
    H = y[j] - y[i]
    a2 = 0.5 * (dr[j] - dr[i]) / H
    b = dr[i]
    c = S[i] - level
    disc = max(b * b - 4.0 * a2 * c, 0.0)
    q = -0.5 * (b + np.copysign(np.sqrt(disc), b))
    roots = [c / q] if q != 0.0 else [0.0]
    if a2 != 0.0:
        roots.append(q / a2)
    h = min(roots, key=lambda r: abs(r - np.clip(r, 0.0, H)))
    return float(y[i] + np.clip(h, 0.0, H))


def equivalent_conicity_of_delta_r(
    y_m: np.ndarray, delta_r_m: np.ndarray, amplitude_m: float, method: str = "klingel"
) -> float:
    """Equivalent conicity tan γ_e of Δr(y) (piecewise linear between the samples) at the wheelset
    amplitude `amplitude_m` = (y_max − y_min)/2 of its kinematic motion.

    method="klingel" (EN 15302's principle): the kinematic (Klingel) motion y'' = −Δr(y)/(2 e r0)
    has the energy integral (y')² = (C − S(y))/(e r0), S = ∫Δr dy, between the turning points
    y_min < y_max with S(y_min) = S(y_max) = C (the first points outward from the centre where S
    reaches C); its wavelength is L = 2 √(e r0) ∫ dy/√(C − S), and Klingel's formula solved for the
    conicity, tan γ_e = e r0 (2π/L)² = (π / ∫ dy/√(C − S))², no longer contains e and r0: the
    conicity is a property of Δr(y) alone. C is solved so that (y_max − y_min)/2 = amplitude; an
    amplitude within a dead band (Δr = 0 on an interval around the centre) gives 0 (no restoring
    motion, infinite wavelength).
    method="harmonic": the first harmonic of Δr(y0 + â sin θ), tan γ_e = (1/2πâ) ∫ Δr sin θ dθ,
    y0 the centre (for comparison; not EN 15302's).
    """
    y = np.asarray(y_m, dtype=float)
    dr = np.asarray(delta_r_m, dtype=float)
    a = float(amplitude_m)
    if y.ndim != 1 or y.shape != dr.shape or y.size < 3:
        raise ValueError("y and Δr must be 1-D arrays of the same length (at least 3 samples)")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(dr)) and np.all(np.diff(y) > 0.0)):
        raise ValueError("y must increase strictly and y, Δr be finite")
    if not (0.0 < a < 0.5 * (y[-1] - y[0])):
        raise ValueError(
            f"amplitude {a * 1e3:g} mm is outside the table ({y[0] * 1e3:g} to {y[-1] * 1e3:g} mm)"
        )
    ya, yb = _centre(y, dr)
    nodes, weights = _gauss()
    if method == "harmonic":
        y0 = 0.5 * (ya + yb)
        theta = np.pi * (nodes + 1.0)  # [0, 2π]
        values = np.interp(y0 + a * np.sin(theta), y, dr) * np.sin(theta)
        return float(np.pi * np.dot(weights, values) / (2.0 * np.pi * a))
    if method != "klingel":
        raise ValueError(f"method must be 'klingel' or 'harmonic', got {method!r}")
    if a <= 0.5 * (yb - ya):
        return 0.0
    y, dr = _with_node(y, dr, ya)
    y, dr = _with_node(y, dr, yb)
    S = _primitive(y, dr)
    kb = int(np.flatnonzero(y == yb)[0])
    ka = int(np.flatnonzero(y == ya)[0])
    # the left branch as the right one of the mirrored function (y → −y, Δr → −Δr keeps S)
    y_left, dr_left, S_left = -y[::-1], -dr[::-1], S[::-1]
    ka_left = y.size - 1 - ka
    S_min = float(S[kb])

    def turning_points(level: float) -> tuple[float, float]:
        return -_outward_crossing(y_left, S_left, dr_left, ka_left, level), _outward_crossing(
            y, S, dr, kb, level
        )

    top = min(float(S[kb:].max()), float(S[: ka + 1].max()))
    lo, hi = turning_points(top)
    if not (top > S_min and 0.5 * (hi - lo) >= a):
        raise ValueError(
            f"amplitude {a * 1e3:g} mm: the motion's turning points are beyond the table "
            f"({y[0] * 1e3:g} to {y[-1] * 1e3:g} mm)"
        )

    def excess(level: float) -> float:
        y_min, y_max = turning_points(level)
        return 0.5 * (y_max - y_min) - a

    span = top - S_min

    def level(u: float) -> float:  # u ∈ [0, 1] → [S_min, top], exactly top at 1
        return top if u >= 1.0 else S_min + u * span

    # the project's brentq, SciPy's bit for bit (its default maxiter): SciPy costs 0.45 s to import
    C = level(brentq(lambda u: excess(level(u)), 0.0, 1.0, xtol=1e-15, rtol=1e-14, maxiter=100))
    y_min, y_max = turning_points(C)
    c, h = 0.5 * (y_max + y_min), 0.5 * (y_max - y_min)
    theta = 0.5 * np.pi * nodes  # y = c + h sin θ, θ ∈ (−π/2, π/2): regular at the turning points
    drop = np.maximum(C - _S_at(y, S, dr, c + h * np.sin(theta)), 1e-300)
    time_integral = 0.5 * np.pi * np.dot(weights, h * np.cos(theta) / np.sqrt(drop))
    return float((np.pi / time_integral) ** 2)
