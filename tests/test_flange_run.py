"""Runs on S1002/60E1 (mode1-lateral-flange): the flanges bound the lateral motion, a flange
contact is summarised with Nadal at its own angle, a wheelset past its flange stops the run as
"derailed" with a valid recording (orchestrator/analysis/flange.py)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from orchestrator.analysis.flange import flange_reach_m
from orchestrator.recording import read_recording
from orchestrator.recording.reader import read_json_metadata
from orchestrator.run import RunOptions, execute
from track_service.physics.parameters import ContactParameters, ProfileSpec

# flange impacts need short exchanges: with 1 ms the first impact diverged (docs/contact.md)
SHORT_STEPS = ["run.communication_step_s=0.0002", "run.substeps=2"]


def _relative_y(path: Path, w: int) -> np.ndarray:
    rec = read_recording(path)
    track = rec[f"/track/wheelset{w}"]
    return rec[f"/vehicle/wheelset{w}"]["y"] - 0.5 * (track["left.lateral"] + track["right.lateral"])


def test_flange_reach_of_s1002_on_60e1() -> None:
    reach = flange_reach_m(ContactParameters(profile=ProfileSpec()))
    assert reach is not None and 9e-3 < reach < 11e-3  # the flank passes 45° near 10.3 mm
    assert flange_reach_m(ContactParameters()) is None  # the cone has no flange


@pytest.mark.slow
def test_a_flanging_run_stays_within_the_flange_clearance(tmp_path: Path) -> None:
    """Twice mode 1's alignment: the wheelsets hit their flanges and stay within the flange
    clearance (6.30 mm) plus the contact's deformation, where the conical tread drifts 169 mm."""
    out = tmp_path / "flange.mcap"
    overrides = ["track.lateral.amplitude_m=0.02", "run.track_length_m=30", *SHORT_STEPS]
    result = execute(
        RunOptions("mode1-lateral-flange", overrides, out=out, transport="direct", progress=False)
    )
    assert result.status == "completed", result.message
    flange = result.flange
    assert flange["occurred"] and 0.2 < flange["first_time_s"] < 0.5
    assert flange["max_normal_force_N"] > 10e3
    # Nadal at the flange's angle (< 70°: the contact sits on the flank's lower part) is below 1.2
    assert 0.3 < flange["nadal_limit_at_flange_angle"] < 1.2
    for w in range(1, 5):
        y = np.abs(_relative_y(out, w)).max()
        assert 5.5e-3 < y < 6.3e-3 + 0.2e-3, w
    rec = read_recording(out)
    touched = (
        rec["/contact/wheelset1"]["left.flange_in_contact"]
        | rec["/contact/wheelset1"]["right.flange_in_contact"]
    )
    assert touched.any()


@pytest.mark.slow
def test_mode1_lateral_on_profiles_stays_within_the_flange_clearance(tmp_path: Path) -> None:
    """The issue's case: mode 1's alignment at 85 km/h, where the conical tread drifts 169 mm; on
    S1002/60E1 the wheelsets stay within the flange clearance, no wheel leaves its rail."""
    out = tmp_path / "m1.mcap"
    result = execute(
        RunOptions(
            "mode1-lateral-flange", ["run.track_length_m=150"], out=out, transport="direct", progress=False
        )
    )
    assert result.status == "completed", result.message
    assert result.contact_loss_s == 0.0
    clearance = result.flange["clearance_m"]
    for w in range(1, 5):
        y = np.abs(_relative_y(out, w)).max()
        assert 4e-3 < y < clearance, w  # the resonance drives it to the flange root, not beyond
    assert result.indices["wheel_unloading"]["max"] < 0.6


def test_a_wheelset_past_its_flange_stops_the_run_as_derailed(tmp_path: Path) -> None:
    out = tmp_path / "derail.mcap"
    overrides = ['vehicle.parameters."initial.wheelset1.y"=0.012', "run.track_length_m=3"]
    result = execute(
        RunOptions("mode1-lateral-flange", overrides, out=out, transport="direct", progress=False)
    )
    assert result.status == "derailed" and not result.ok
    assert "wheelset1 derailed" in result.message and "flange's reach" in result.message
    rec = read_recording(out)  # valid, with the derailing step in it
    assert rec["/vehicle/wheelset1"]["y"][-1] == pytest.approx(0.012, abs=1e-4)
    assert read_json_metadata(out)["summary"]["status"] == "derailed"


def test_a_run_that_diverges_right_after_its_wheelset_derails_ends_derailed(tmp_path: Path) -> None:
    """A 20 mm alignment at 2 ms exchanges: wheelset 1 climbs its flange (step 159, t = 0.318 s)
    and the next step's state diverges before that derailing step is booked; the booking after the
    loop reports the derailment (it raised out of the run before, leaving an unclosed .part)."""
    out = tmp_path / "climb.mcap"
    overrides = ["track.lateral.amplitude_m=0.02", "run.track_length_m=30"]
    overrides += ["run.communication_step_s=0.002", "run.substeps=10"]
    result = execute(
        RunOptions("mode1-lateral-flange", overrides, out=out, transport="direct", progress=False)
    )
    assert result.status == "derailed" and "wheelset1 derailed at t = 0.3180 s" in result.message
    assert read_json_metadata(out)["summary"]["status"] == "derailed"
    assert read_recording(out, ["/vehicle/wheelset1"])["/vehicle/wheelset1"]["log_time_ns"][-1] == 318_000_000


def test_wheel_forces_resolve_both_points_in_the_track_frame() -> None:
    from orchestrator.analysis.indices import wheel_forces_N

    zero = np.zeros((4, 2))
    flank = np.full((4, 2), np.radians(70.0))
    n = np.full((4, 2), 50e3)
    q, y = wheel_forces_N(zero, zero, zero, n, zero, flank)  # the flange alone, no creep
    assert np.allclose(q, 50e3 * np.cos(flank))
    assert np.allclose(y[:, 0], -50e3 * np.sin(flank[:, 0])) and np.allclose(
        y[:, 1], 50e3 * np.sin(flank[:, 1])
    )
    assert np.allclose(np.abs(y) / q, np.tan(flank))  # Nadal's Y/Q of a frictionless flange


HUNT = """
name = "hunt-s1002"
description = "stability-kick on S1002/60E1: wheelset 1 yawed 2 mrad on perfect tangent track"
[run]
speed_kmh = {speed_kmh}
track_length_m = {track_length_m}
communication_step_s = 0.0002
coupling = "newmark"
substeps = 2
[vehicle.parameters]
"initial.wheelset1.yaw" = 0.002
[contact.profile]
wheel = "S1002"
rail = "60E1"
"""


@pytest.mark.slow
@pytest.mark.parametrize(("speed_kmh", "track_length_m"), [(80, 70.0), (140, 100.0)])
def test_a_kick_decays_below_the_critical_speed_and_becomes_a_flange_bounded_limit_cycle_above(
    tmp_path: Path, speed_kmh: float, track_length_m: float
) -> None:
    """The nonlinear truth of `railcosim stability` on S1002/60E1 (linear critical speed 116.0
    km/h, docs/stability.md): at 80 km/h wheelset 1's kick decays; at 140 km/h it grows into
    hunting that the flange root and flange bound near their clearance (6.30 mm),
    with the same amplitude cycle after cycle (a limit cycle, not a drift)."""
    scenario = tmp_path / "hunt.toml"
    scenario.write_text(HUNT.format(speed_kmh=speed_kmh, track_length_m=track_length_m))
    out = tmp_path / "hunt.mcap"
    result = execute(RunOptions(str(scenario), out=out, progress=False))
    assert result.ok, result.message
    y = _relative_y(out, 1)
    t = read_recording(out, ["/vehicle/wheelset1"])["/vehicle/wheelset1"]["log_time_ns"] * 1e-9
    windows = [np.abs(y[(t >= a) & (t < a + 0.5)]).max() for a in np.arange(0.0, t[-1] - 0.49, 0.5)]
    if speed_kmh < 116:
        assert not result.flange["occurred"]
        assert windows[-1] < 0.93 * windows[0]  # decaying
        assert all(b <= a * 1.001 for a, b in itertools.pairwise(windows))
    else:
        assert result.flange["occurred"] and result.flange["first_time_s"] < 2.0
        clearance = result.flange["clearance_m"]
        late = windows[-2:]  # after the growth (from 1.5 s): every half second the same
        # the cycle turns on the flange root and the flange point (touching from 6.2 mm), 0.16 mm
        # inside the rolled wheelset's clearance 6.30 mm (6.14 mm; 6.26 mm before 2026-12-18, when
        # the root's tread point had 2-8x its own Hertz constant: docs/contact.md)
        assert all(clearance - 0.2e-3 < w < clearance + 0.5e-3 for w in late), (late, clearance)
        assert max(late) - min(late) < 0.05e-3
