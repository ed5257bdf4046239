"""The coupling's accuracy against the monolithic reference, per packaged scenario (issue 16).

Every run is in-process on LENGTH_M of track with the internal Newmark step DT_S, so a
difference is the coupling's alone; errors are `compare.every_signal_errors` (every DOF, the
per-wheel normal and creep forces), the max over those signals. tests/test_coupling_accuracy.py
asserts the thresholds on exactly these numbers; `python -m orchestrator.analysis.coupling_accuracy`
prints the table docs/coupling.md shows (nothing in it is typed in by hand).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from functools import cache

from orchestrator.analysis.compare import Trace, every_signal_errors, simulate
from orchestrator.scenario import Scenario, load_scenario, packaged_scenarios
from vehicle_fmu.variables import DOF_NAMES

LENGTH_M = 30.0  # 10 m lead-in plus 20 m of irregularity: the coupling error shows at once
DT_S = 0.0002  # the internal Newmark step of every run (reference and co-simulation)
REFERENCE_STEP_S = 0.001  # the monolithic reference's communication step (its output points)
TARGET = 1e-3  # max error relative to the response amplitude (issue 16)
SERIES_S = (0.004, 0.002, 0.001)  # the step-halving series of the observed order
LONG_STEP_S = 0.01  # the step every scenario is also measured at
# the communication steps a scenario's default is chosen from, longest first
CANDIDATES_S = (0.01, 0.008, 0.004, 0.002, 0.001)
# Scenarios that miss TARGET at every candidate, with why (measured, docs/coupling.md):
KNOWN_GAPS = {
    "mode1-lateral-flange": "on S1002/60E1 the tread's field-side point jumps where its two "
    "minima at ±0.23 mm (one conformal patch: a crest of 1.4-10 um, each vanishing 8 and 20 um above "
    "the touch, under the 77 um static approach) are one point: gamma, the radius and C_H step in "
    "one 0.05 mm cell, the FMU's step-start linearisation misses the normal and longitudinal force "
    "there (4.3, 1.8, 0.56, 0.115 at 4, 2, 1, 0.4 ms: first order; 4.5, 2.2, 0.70, 0.13 before the "
    "pair at ±4.98 mm became two points, 2026-12-18). Second order once the step resolves the "
    "jump (below 0.4 ms at an internal 0.05 ms: PROFILE_CASES), every DOF within TARGET at 0.2 ms; "
    "the forces are beyond it even at 0.1 ms, as the reference is against itself. Fix: a "
    "conformal-patch contact there (docs/coupling.md)",
}


def variant(name: str, overrides: Sequence[str] = (), **run: object) -> Scenario:
    """A packaged scenario with `--set`-style overrides and [run] values."""
    extra = [f"run.{key}={value!r}".replace("'", '"') for key, value in run.items()]
    return load_scenario(name, [*overrides, *extra])


def run_at(
    name: str, coupling: str, step_s: float, dt_s: float = DT_S, overrides: tuple[str, ...] = ()
) -> Trace:
    """The scenario (with `--set`-style `overrides`) on LENGTH_M with `coupling` at communication
    step `step_s`, internal step `dt_s` (DT_S unless told); computed once per process."""
    return _run_at(name, coupling, step_s, dt_s, tuple(overrides))


@cache  # every argument positional: one cache entry per run, however it was asked for
def _run_at(name: str, coupling: str, step_s: float, dt_s: float, overrides: tuple[str, ...]) -> Trace:
    substeps = round(step_s / dt_s)
    if abs(substeps * dt_s - step_s) > 1e-12:
        raise ValueError(f"step {step_s} s is not a multiple of the internal step {dt_s} s")
    return simulate(
        variant(
            name,
            overrides,
            track_length_m=LENGTH_M,
            coupling=coupling,
            communication_step_s=step_s,
            substeps=substeps,
        )
    )


def reference(name: str, overrides: tuple[str, ...] = (), dt_s: float = DT_S) -> Trace:
    return run_at(name, "monolithic", REFERENCE_STEP_S, dt_s, overrides)


def max_error(
    name: str,
    step_s: float,
    coupling: str = "newmark",
    overrides: tuple[str, ...] = (),
    dt_s: float = DT_S,
) -> tuple[float, str]:
    """(max error over every signal, the signal where it is) of `coupling` at `step_s`, both runs
    at the internal step `dt_s`."""
    errors = signal_errors(name, step_s, coupling, overrides, dt_s)
    worst = max(errors, key=errors.__getitem__)
    return errors[worst], worst


def signal_errors(
    name: str,
    step_s: float,
    coupling: str = "newmark",
    overrides: tuple[str, ...] = (),
    dt_s: float = DT_S,
    start_s: float = 0.0,
) -> dict[str, float]:
    """`compare.every_signal_errors` of `coupling` at `step_s` against the reference, both at `dt_s`,
    over the run from `start_s` on (amplitudes too; e.g. after a start's transient)."""
    run, ref = run_at(name, coupling, step_s, dt_s, overrides), reference(name, overrides, dt_s)
    if start_s > 0.0:
        start_ns = round(start_s * 1e9)
        run, ref = _from(run, start_ns), _from(ref, start_ns)
    return every_signal_errors(run, ref)


def _from(trace: Trace, start_ns: int) -> Trace:
    keep = trace.time_ns >= start_ns
    forces = {field: values[keep] for field, values in trace.wheel_force_N.items()}
    return Trace(
        trace.time_ns[keep], trace.displacement[keep], trace.normal_force_N[keep], trace.status, forces
    )


def max_error_from(
    name: str, step_s: float, start_s: float, overrides: tuple[str, ...] = ()
) -> tuple[float, str]:
    """`max_error` over the run from `start_s` on (amplitudes too), e.g. after a start's transient."""
    errors = signal_errors(name, step_s, "newmark", overrides, DT_S, start_s)
    worst = max(errors, key=errors.__getitem__)
    return errors[worst], worst


def reference_own_error(
    name: str, fine_dt_s: float, overrides: tuple[str, ...] = (), dt_s: float = DT_S
) -> dict[str, float]:
    """Per signal, the monolithic reference (internal step `dt_s`) against itself at `fine_dt_s`:
    how far the reference resolves each signal — below it, 0.1 % against it means nothing."""
    return every_signal_errors(
        reference(name, overrides, dt_s), run_at(name, "monolithic", REFERENCE_STEP_S, fine_dt_s, overrides)
    )


# The profile cases at a finer internal step (docs/coupling.md, "The tread's jump and the flange"):
# mode1-lateral-flange as packaged (no flange contact: its tread's contact point jumps), and the
# flanging case, its alignment raised to 14 mm so that the flanges are hit within LENGTH_M
PROFILE_CASES = {
    "mode1-lateral-flange": ("mode1-lateral-flange", ()),
    "flanging (14 mm)": ("mode1-lateral-flange", ("track.lateral.amplitude_m=0.014",)),
}
FINE_DT_S = 5e-5
FINE_SERIES_S = (0.002, 0.001, 0.0004, 0.0002, 0.0001)


def profile_rows() -> list[str]:
    """docs/coupling.md's second table: the profile cases at the internal step FINE_DT_S, the error
    (with its signal) over FINE_SERIES_S and the reference's own error at FINE_DT_S / 2."""
    rows = [
        "| case | " + " | ".join(f"{1000 * h:g} ms" for h in FINE_SERIES_S) + " | orders | "
        f"reference {1000 * FINE_DT_S:g} against {500 * FINE_DT_S:g} ms | DOFs only, 1 and 0.2 ms |",
        "|---|" + "---|" * len(FINE_SERIES_S) + "---|---|---|",
    ]
    for label, (name, overrides) in PROFILE_CASES.items():
        errors = [max_error(name, h, overrides=overrides, dt_s=FINE_DT_S) for h in FINE_SERIES_S]
        finite = [(h, e) for h, (e, _) in zip(FINE_SERIES_S, errors, strict=True) if math.isfinite(e)]
        own = reference_own_error(name, FINE_DT_S / 2, overrides, FINE_DT_S)
        worst = max(own, key=own.__getitem__)
        cells = [f"{e:.1e} ({signal})" if math.isfinite(e) else "diverged" for e, signal in errors]
        rows.append(
            f"| {label} | "
            + " | ".join(cells)
            + " | "
            + ", ".join(f"{o:.1f}" for o in orders([e for _, e in finite], [h for h, _ in finite]))
            + f" | {own[worst]:.1e} ({worst}) | "
            + ", ".join(f"{dof_error(name, h, overrides, FINE_DT_S):.1e}" for h in (0.001, 0.0002))
            + " |"
        )
    return rows


def dof_error(name: str, step_s: float, overrides: tuple[str, ...] = (), dt_s: float = DT_S) -> float:
    """`max_error` over the 25 DOFs alone (no per-wheel force)."""
    errors = signal_errors(name, step_s, "newmark", overrides, dt_s)
    return max(errors[dof] for dof in DOF_NAMES)


def longest_step_s(name: str) -> float | None:
    """The longest of CANDIDATES_S at which the scenario, and at every shorter candidate too,
    meets TARGET (a step between two contact resonances does not count); None if none does."""
    best = None
    for step_s in reversed(CANDIDATES_S):
        if max_error(name, step_s)[0] > TARGET:
            break
        best = step_s
    return best


def own_step_s(name: str) -> float:
    """The scenario's own (default) communication step."""
    return float(load_scenario(name).run["communication_step_s"])


def orders(errors: Sequence[float], steps_s: Sequence[float] = SERIES_S) -> list[float]:
    """Observed orders of a series of errors at `steps_s` (SERIES_S: step halving)."""
    return [
        math.log(errors[k] / errors[k + 1]) / math.log(steps_s[k] / steps_s[k + 1])
        for k in range(len(errors) - 1)
    ]


def _ms(step_s: float | None) -> str:
    return "none" if step_s is None else f"{1000 * step_s:g} ms"


def table_rows(names: Sequence[str]) -> list[str]:
    """docs/coupling.md's table: per scenario its default step and the error there, the error
    at 10 ms (with the signal where it is largest), the step-halving series and its orders, and
    the longest candidate step meeting TARGET."""
    rows = [
        "| scenario | default step | error there | 10 ms | "
        + " | ".join(f"{1000 * h:g} ms" for h in SERIES_S)
        + " | orders | longest step ≤ 1e-3 |",
        "|---|---|---|---|" + "---|" * len(SERIES_S) + "---|---|",
    ]
    for name in names:
        own = own_step_s(name)
        own_error, own_signal = max_error(name, own)
        long_error, long_signal = max_error(name, LONG_STEP_S)
        series = [max_error(name, h)[0] for h in SERIES_S]
        rows.append(
            f"| {name} | {_ms(own)} | {own_error:.1e} ({own_signal}) | "
            f"{long_error:.1e} ({long_signal}) | "
            + " | ".join(f"{e:.1e}" for e in series)
            + " | "
            + ", ".join(f"{o:.1f}" for o in orders(series))
            + f" | {_ms(longest_step_s(name))} |"
        )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m orchestrator.analysis.coupling_accuracy",
        description="Print docs/coupling.md's accuracy table: newmark against the monolithic "
        f"reference, {LENGTH_M:g} m, internal step {1000 * DT_S:g} ms, max error over every DOF "
        "and the per-wheel normal and creep forces relative to the response amplitude.",
    )
    parser.add_argument("scenarios", nargs="*", help="packaged scenario names (default: all)")
    args = parser.parse_args(argv)
    for row in table_rows(args.scenarios or packaged_scenarios()):
        print(row, flush=True)
    if not args.scenarios:
        print(f"\nThe profile cases at the internal step {1000 * FINE_DT_S:g} ms:\n", flush=True)
        for row in profile_rows():
            print(row, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
