"""PNG plots of a sweep: response amplitude against speed, one figure per body, one panel per DOF.

One line per combination of the other grid values; the critical speeds of the modes whose
dominant DOFs are the panel's DOF as vertical lines in the line's colour, dashed for the free
vehicle (the paper's Table 4), dotted on the track.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes

from orchestrator.sweep.lines import EXCITED_FLOOR, SHOWN_DOFS, Line

ANGLES = ("roll", "pitch", "yaw")
DYNAMIC_RANGE = 1e4  # log axes show four decades below the panel's largest amplitude


def _unit(dof: str) -> str:
    return "mrad" if dof in ANGLES else "mm"


def _panel(ax: Axes, lines: Sequence[Line], body: str, dof: str) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.transforms import blended_transform_factory

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    name = f"{body}.{dof}"
    top = max(
        (float(np.nanmax(ln.amplitude[name])) for ln in lines if np.isfinite(ln.amplitude[name]).any()),
        default=0.0,
    )
    lo = min(float(ln.speeds_kmh.min()) for ln in lines)
    hi = max(float(ln.speeds_kmh.max()) for ln in lines)
    for k, line in enumerate(lines):
        colour = colours[k % len(colours)]
        ax.plot(line.speeds_kmh, line.amplitude[name] * 1e3, "o-", ms=3, color=colour, label=line.label)
        text_at = blended_transform_factory(ax.transData, ax.transAxes)
        for cs in line.critical:
            if cs.concerns(body, dof) and lo <= cs.speed_kmh <= hi:
                ax.axvline(
                    cs.speed_kmh, color=colour, lw=1, alpha=0.8, ls="--" if cs.analysis == "free" else ":"
                )
                ax.text(
                    cs.speed_kmh,
                    0.98,
                    f" {cs.label}",
                    transform=text_at,
                    rotation=90,
                    va="top",
                    ha="right",
                    fontsize=7,
                    color=colour,
                )
    ax.set_title(f"{body} {dof}")
    ax.set_xlabel("speed km/h")
    ax.set_ylabel(f"amplitude {_unit(dof)}")
    ax.grid(True, alpha=0.3)
    if top >= EXCITED_FLOOR:
        ax.set_yscale("log")
        ax.set_ylim(top * 1e3 / DYNAMIC_RANGE, top * 1e3 * 2)
    else:
        ax.text(0.5, 0.7, "not excited", transform=ax.transAxes, ha="center", color="grey")


def plot_amplitudes(lines: Sequence[Line], out_dir: Path, title: str) -> list[Path]:
    """One PNG per shown body: `amplitude-<body>.png`; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display (workers, CI)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    written = []
    for body, dofs in SHOWN_DOFS.items():
        fig, axes = plt.subplots(1, len(dofs), figsize=(4.2 * len(dofs), 4.2), squeeze=False)
        for ax, dof in zip(axes[0], dofs, strict=True):
            _panel(ax, lines, body, dof)
        handles, labels = axes[0][0].get_legend_handles_labels()
        handles += [Line2D([], [], color="k", ls="--", lw=1), Line2D([], [], color="k", ls=":", lw=1)]
        labels += [
            "free vehicle critical speed (F: Table 4 mode)",
            "on-track critical speed (T: mode with contact)",
        ]
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8)
        fig.suptitle(f"{title}: {body}, half peak-to-peak over the last third of each run")
        fig.tight_layout(rect=(0, 0.1, 1, 0.95))
        path = out_dir / f"amplitude-{body}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
