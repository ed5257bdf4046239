"""results.csv of a sweep: its columns, the rows already done, and atomic rewrites.

The whole table is rewritten (temporary file, then rename) each time a case finishes, so a sweep
killed at any moment leaves a complete table of the cases finished so far.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from orchestrator.sweep.case import INDEX_COLUMNS
from orchestrator.sweep.file import Case, SweepSpec, format_value
from vehicle_fmu.variables import DOF_NAMES

RESULTS_NAME = "results.csv"
EXTRA_COLUMNS = ("steps_done", "steps_planned", "contact_loss_s", "wall_s", "recording")


def columns(spec: SweepSpec) -> list[str]:
    return [
        "case",
        "status",
        "error",
        *spec.grid,
        *(f"{name}.amplitude" for name in DOF_NAMES),
        *(f"{name}.peak" for name in DOF_NAMES),
        *INDEX_COLUMNS,
        *EXTRA_COLUMNS,
    ]


def case_row(case: Case, result: Mapping[str, Any]) -> dict[str, str]:
    """The table row of a finished case: its grid values and the worker's result, as text."""
    row = {key: format_value(value) for key, value in case.values.items()}
    row.update({key: _cell(value) for key, value in result.items() if key not in case.values})
    if row.get("recording"):
        row["recording"] = Path(row["recording"]).name  # next to results.csv: the folder may move
    return row


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def read_rows(path: Path) -> dict[str, dict[str, str]]:
    """Rows of an existing results.csv by case id (empty when there is none)."""
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        return {row["case"]: row for row in csv.DictReader(f) if row.get("case")}


def is_done(row: Mapping[str, str] | None, case: Case, out_dir: Path) -> bool:
    """Completed, with the same grid values, and its recording still there."""
    if row is None or row.get("status") != "completed":
        return False
    if any(row.get(key) != format_value(value) for key, value in case.values.items()):
        return False
    recording = row.get("recording", "")
    return bool(recording) and (out_dir / recording).is_file()


def write_rows(path: Path, header: list[str], rows: Iterable[Mapping[str, str]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=header, extrasaction="ignore", restval="")
        writer.writeheader()
        for row in sorted(rows, key=lambda r: r["case"]):
            writer.writerow(row)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)  # readers see the old table or the new one, never half of one
