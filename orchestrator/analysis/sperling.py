"""Sperling ride index W_z: the classic single-harmonic formula and the spectral form.

PHYSICS_NOTES.md §6.1. Accelerations enter in m/s² and are converted to cm/s² here, because
Sperling's constants are defined for cm/s².

Spectral form (smooth weighting of the public codes):
    B_s(f) = 0.588 √{[1.911 f² + (0.25 f²)²] / [(1 − 0.277 f²)² + (1.563 f − 0.0368 f³)²]}  vertical
    B_w(f) = 1.25 B_s(f)                                                                       lateral
    W_z = [∫ B²(f) · 2 G(f) df]^(1/6.67),  G = one-sided PSD of the acceleration in (cm/s²)²/Hz.
The factor 2 (peak² = 2 rms²) makes a single harmonic reproduce the classic formula to within the
few per cent by which the smooth B_s differs from the piecewise F(f).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Direction = Literal["vertical", "lateral"]

EXPONENT = 1.0 / 6.67  # Sperling's exponent on the weighted mean square (≈ 0.15)
CM_PER_M = 100.0
LATERAL_FACTOR = 1.25  # B_w = 1.25 B_s


def weighting(f_hz: np.ndarray | float, direction: Direction = "vertical") -> np.ndarray:
    """The smooth Sperling weighting B_s (vertical) or B_w (lateral) at frequencies f_hz."""
    f = np.asarray(f_hz, dtype=float)
    f2 = f * f
    num = 1.911 * f2 + (0.25 * f2) ** 2
    den = (1.0 - 0.277 * f2) ** 2 + (1.563 * f - 0.0368 * f2 * f) ** 2
    b = 0.588 * np.sqrt(num / den)
    return b * LATERAL_FACTOR if direction == "lateral" else b


def classic_weighting_F(f_hz: float, direction: Direction = "vertical") -> float:
    """Sperling's piecewise frequency factor F(f) of the single-harmonic formula."""
    f = f_hz
    if direction == "vertical":
        return 0.325 * f * f if f < 5.9 else (400.0 / (f * f) if f < 20.0 else 1.0)
    return 0.8 * f * f if f < 5.4 else (650.0 / (f * f) if f < 26.0 else 1.0)


def wz_classic(peak_accel_mps2: float, f_hz: float, direction: Direction = "vertical") -> float:
    """W_z = 0.896 (a³ F(f) / f)^(1/10) for one harmonic of peak acceleration a (here in m/s²)."""
    a_cm = peak_accel_mps2 * CM_PER_M
    return 0.896 * (a_cm**3 * classic_weighting_F(f_hz, direction) / f_hz) ** 0.1


def wz_harmonic_spectral(peak_accel_mps2: float, f_hz: float, direction: Direction = "vertical") -> float:
    """The spectral form evaluated exactly for one harmonic: [B²(f) · a²]^(1/6.67)."""
    b = float(weighting(f_hz, direction))
    return (b * b * (peak_accel_mps2 * CM_PER_M) ** 2) ** EXPONENT


class SpectralWz:
    """W_z of fixed-length sample blocks by the spectral form (periodogram with a Hann window).

    Built once per (block length, sample rate, direction): the window, the weights B² on the FFT
    bins inside the band and the PSD scaling are precomputed, so `__call__` is one rfft and a dot
    product. The mean is removed first (a constant acceleration is not ride vibration).
    """

    def __init__(
        self,
        n_samples: int,
        dt_s: float,
        direction: Direction = "vertical",
        band_hz: tuple[float, float] = (0.5, 30.0),
    ) -> None:
        if n_samples < 8:
            raise ValueError(f"a Sperling block needs at least 8 samples, got {n_samples}")
        self.n_samples = n_samples
        self.window = np.hanning(n_samples + 1)[:-1]  # periodic Hann: exact on whole periods
        freqs = np.fft.rfftfreq(n_samples, dt_s)
        df = 1.0 / (n_samples * dt_s)
        in_band = (freqs >= band_hz[0]) & (freqs <= band_hz[1]) & (freqs > 0.0)
        # one-sided density G_k = 2 |X_k|² dt / Σw² (bins other than DC and Nyquist);
        # W_z² integrand B² · 2G · df, accelerations converted to cm/s²
        scale = 2.0 * dt_s / float(np.sum(self.window**2)) * 2.0 * df * CM_PER_M**2
        self._weights = (
            np.where(in_band, weighting(np.where(freqs > 0, freqs, 1.0), direction) ** 2, 0.0) * scale
        )
        if n_samples % 2 == 0:
            self._weights[-1] *= 0.5  # the Nyquist bin has no mirror image to fold in

    def __call__(self, accel_mps2: np.ndarray) -> float:
        x = np.asarray(accel_mps2, dtype=float)
        if x.shape != (self.n_samples,):
            raise ValueError(f"expected {self.n_samples} samples, got shape {x.shape}")
        spectrum = np.fft.rfft((x - x.mean()) * self.window)
        power = spectrum.real**2 + spectrum.imag**2
        return float(np.dot(self._weights, power)) ** EXPONENT
