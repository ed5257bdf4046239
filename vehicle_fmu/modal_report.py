"""Text layout of the modal analysis, as the paper lays out Tables 3 and 4."""

from __future__ import annotations

import math

from vehicle_fmu.modal import PAPER_WAVELENGTHS_M, ZETA_PEAK_LIMIT, ModalResult, _wavelength_key


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def table3(result: ModalResult, title: str = "Table 3. Frequencies, periods and damping ratios") -> str:
    lines = [title, ""]
    header = (
        f"{'No':>5} {'ω_n rad/s':>10} {'ω_d rad/s':>10} {'f_n Hz':>8} {'f_d Hz':>8} "
        f"{'T_n s':>7} {'T_d s':>7} {'ζ':>6} {'mult':>4}  dominant DOFs"
    )
    lines += [header, "-" * len(header)]
    for m in result.modes:
        lines.append(
            f"{_ordinal(m.n):>5} {m.omega_n:10.3f} {m.omega_d:10.3f} {m.f_n:8.3f} {m.f_d:8.3f} "
            f"{m.T_n:7.3f} {m.T_d:7.3f} {m.zeta:6.3f} {m.multiplicity:4d}  " + ", ".join(m.dominant_dofs)
        )
    lines.append("")
    if result.rigid_body_modes:
        lines.append(
            f"{result.rigid_body_modes} rigid-body modes (ω = 0), not listed: the free "
            "vehicle is not held vertically; they involve " + ", ".join(result.rigid_body_dofs)
        )
    else:
        lines.append("No rigid-body modes.")
    if not result.classical_damping:
        lines.append("Damping is not classical here: ζ is the diagonal modal approximation φᵀCφ/(2ω).")
    return "\n".join(lines)


def table4(
    result: ModalResult,
    title: str = "Table 4. Critical speeds and dynamic amplification factors",
    paper_wavelengths: bool = True,
) -> str:
    """Amplification factors per mode; V_R at the paper's wavelength of each mode (only
    meaningful for the free vehicle, whose modes the paper numbers) and at every wavelength."""
    lines = [title, ""]
    header = (
        f"{'Mode':>5} {'l m':>7} {'V_R km/h':>9} {'R_D=R_A':>8} {'R_V':>7}   "
        f"{'R_D exact ζ':>11} {'R_V exact ζ':>11}"
    )
    lines += [header, "-" * len(header)]
    notes = []
    for m in result.modes:
        i = m.n - 1
        if paper_wavelengths and i < len(PAPER_WAVELENGTHS_M):
            l = PAPER_WAVELENGTHS_M[i]
            v = m.omega_d * l / (2 * math.pi) * 3.6
            l_text, v_text = f"{l:7g}", f"{v:9.0f}"
        else:
            l_text, v_text = f"{'-':>7}", f"{'-':>9}"
        flag = "" if m.displacement_peak else " *"
        lines.append(
            f"{_ordinal(m.n):>5} {l_text} {v_text} {m.R_D_rounded_zeta:8.3f} "
            f"{m.R_V_rounded_zeta:7.3f}   {m.R_D:11.3f} {m.R_V:11.3f}{flag}"
        )
        if not m.displacement_peak:
            notes.append(m.n)
    lines.append("")
    lines.append(
        "R_D, R_V as the paper prints them use ζ rounded to three decimals; the "
        "'exact ζ' columns use the unrounded damping ratio."
    )
    if notes:
        lines.append(
            f"* Modes {', '.join(_ordinal(n) for n in notes)}: ζ > 1/√2 = {ZETA_PEAK_LIMIT:.3f}, so "
            "the displacement response has no resonance peak and R_D = 1/(2ζ√(1−ζ²)) describes "
            "nothing physical (the paper prints it anyway); R_V = 1/(2ζ) still holds at Ω = ω."
        )
    lines += ["", "Critical speeds V_R = ω_d·l/(2π) [km/h] for each irregularity wavelength l:", ""]
    keys = [_wavelength_key(l) for l in result.wavelengths_m]
    lines.append(f"{'Mode':>5} " + " ".join(f"{k + ' m':>9}" for k in keys))
    for m in result.modes:
        lines.append(f"{_ordinal(m.n):>5} " + " ".join(f"{m.critical_speed_kmh[k]:9.1f}" for k in keys))
    return "\n".join(lines)
