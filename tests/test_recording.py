"""The MCAP recording: topics, schemas, time base, metadata, Foxglove messages, crash recovery.

Synthetic data only (no FMU, no Zenoh): orchestrator.recording_bench.synthetic_step.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from orchestrator import schemas
from orchestrator.indices import IndexCalculator
from orchestrator.recording import Recorder, read_json_metadata, recover
from orchestrator.recording_bench import STATIC_WHEEL_LOAD_N, synthetic_step
from orchestrator.scene import FRAME_NAMES, VehicleFrames, quaternions

TOPICS = (
    *(f"/vehicle/{b}" for b in ("carbody", "bogie1", "bogie2")),
    *(f"/vehicle/wheelset{w}" for w in range(1, 5)),
    *(f"/contact/wheelset{w}" for w in range(1, 5)),
    *(f"/track/wheelset{w}" for w in range(1, 5)),
    "/cosim/step", "/indices", "/tf", "/scene",
)
DT_NS = 10_000_000  # 10 ms steps keep the files small; the code does not care
SCENARIO = {"run": {"speed_kmh": 72.0, "communication_step_s": DT_NS * 1e-9, "track_length_m": 300.0,
                    "coupling": "newmark"}, "track": {"vertical": {"amplitude_m": 0.01}}}
MODAL = {"rigid_body_modes": 5, "modes": [{"n": 1, "f_n": 0.97, "zeta": 0.06}]}
VERSIONS = {"railcosim": "0.1.0", "fmu": "abc123"}


def cosim_of(k: int) -> dict[str, float | int]:
    return {"exchange_rtt_us": 100.0 + k, "fmu_step_us": 30.5, "interface_residual": 1e-9 * k,
            "iterations": 1 + k % 3}


def write_run(path: Path, steps: int, **kwargs: Any) -> Recorder:
    calc = IndexCalculator(DT_NS * 1e-9, 20.0, np.full((4, 2), STATIC_WHEEL_LOAD_N))
    rec = Recorder(path, scenario=SCENARIO, modal=MODAL, versions=VERSIONS, index_calculator=calc,
                   **kwargs)
    for k in range(steps):
        outputs, contact = synthetic_step(k, DT_NS * 1e-9)
        rec.record_step(k, k * DT_NS, outputs, contact, cosim_of(k), track_position_m=20.0 * k * 0.01)
    return rec


def read_all(path: Path) -> tuple[dict[str, list[Any]], Any, dict[str, Any], dict[str, Any]]:
    """Messages by topic (file order), the summary, schemas by topic, channels by topic."""
    by_topic: dict[str, list[Any]] = defaultdict(list)
    schema_of: dict[str, Any] = {}
    channel_of: dict[str, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            by_topic[channel.topic].append(message)
            schema_of[channel.topic] = schema
            channel_of[channel.topic] = channel
    return by_topic, summary, schema_of, channel_of


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    steps = 150
    rec = write_run(path, steps)
    rec.close({"status": "ok", "steps": steps})
    return path, steps


def test_every_topic_once_per_step_with_increasing_log_times(recorded: tuple[Path, int]) -> None:
    path, steps = recorded
    assert not path.with_suffix(".mcap.part").exists()
    by_topic, summary, _, _ = read_all(path)
    assert set(by_topic) == set(TOPICS)
    for topic in TOPICS:
        messages = by_topic[topic]
        assert len(messages) == steps, topic
        times = [m.log_time for m in messages]
        assert times == [k * DT_NS for k in range(steps)], topic  # strictly increasing, = sim time
        assert all(m.publish_time == m.log_time for m in messages)
        assert [m.sequence for m in messages] == list(range(steps))
    stats = summary.statistics
    assert stats.message_count == steps * len(TOPICS)
    assert stats.channel_count == len(TOPICS)
    assert stats.message_end_time == (steps - 1) * DT_NS
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert len(summary.schemas) == 8  # one per message type, written once


def test_every_message_validates_against_its_channel_schema(recorded: tuple[Path, int]) -> None:
    path, _ = recorded
    by_topic, _, schema_of, channel_of = read_all(path)
    for topic, messages in by_topic.items():
        schema = schema_of[topic]
        assert schema.encoding == "jsonschema" and channel_of[topic].message_encoding == "json"
        doc = json.loads(schema.data)
        assert doc["title"] == schema.name
        validator = jsonschema.Draft202012Validator(doc)
        for m in messages:
            validator.validate(json.loads(m.data))


def test_foxglove_topics_use_the_packaged_schemas_and_sim_time_stamps(
        recorded: tuple[Path, int]) -> None:
    path, _ = recorded
    by_topic, _, schema_of, _ = read_all(path)
    assert schema_of["/tf"].name == "foxglove.FrameTransforms"
    assert schema_of["/scene"].name == "foxglove.SceneUpdate"
    for topic, name in (("/tf", schemas.FRAME_TRANSFORMS), ("/scene", schemas.SCENE_UPDATE)):
        assert json.loads(schema_of[topic].data) == schemas.foxglove_schema(name)
    for m in by_topic["/tf"] + by_topic["/scene"]:
        msg = json.loads(m.data)
        stamps = [t["timestamp"] for t in msg.get("transforms", msg.get("entities", []))]
        assert stamps and all(s["sec"] * 10**9 + s["nsec"] == m.log_time for s in stamps)
    tf = json.loads(by_topic["/tf"][0].data)
    assert [t["child_frame_id"] for t in tf["transforms"]] == list(FRAME_NAMES)
    assert {t["parent_frame_id"] for t in tf["transforms"]} == {"world"}
    scene = json.loads(by_topic["/scene"][0].data)
    frames = {e["frame_id"] for e in scene["entities"]}
    assert frames == {*FRAME_NAMES, "world"}
    assert all(e["frame_locked"] for e in scene["entities"])


def test_message_fields_carry_the_step_data(recorded: tuple[Path, int]) -> None:
    path, _ = recorded
    by_topic, _, _, _ = read_all(path)
    k = 17
    outputs, contact = synthetic_step(k, DT_NS * 1e-9)
    body = json.loads(by_topic["/vehicle/bogie2"][k].data)
    assert body["z"] == outputs[6] and body["roll_rate"] == outputs[25 + 7]
    assert body["pitch_accel"] == outputs[50 + 8]
    ws = json.loads(by_topic["/vehicle/wheelset3"][k].data)
    assert [ws[d] for d in ("z", "y", "roll", "yaw")] == outputs[17:21].tolist()
    c = json.loads(by_topic["/contact/wheelset2"][k].data)
    assert c["right"]["normal_force"] == contact.normal_force_N[1, 1]
    assert c["left"]["creepage_spin"] == contact.creepage_spin_per_m[1, 0]
    assert c["left"]["in_contact"] is True
    assert c["generalized"]["moment_yaw"] == contact.generalized_force[1, 3]
    tr = json.loads(by_topic["/track/wheelset4"][k].data)
    assert tr["right"]["lateral"] == contact.irregularity_m[3, 1, 1]
    cs = json.loads(by_topic["/cosim/step"][k].data)
    assert cs == {"step": k, "time": k * DT_NS * 1e-9, **cosim_of(k)}
    idx = json.loads(by_topic["/indices"][k].data)
    assert idx["limits"]["y_over_q"] == pytest.approx(1.2, abs=0.005)
    assert idx["sperling"]["vertical"] is None  # 5 s window not full after 1.5 s


def test_frames_follow_the_dofs(recorded: tuple[Path, int]) -> None:
    path, _ = recorded
    by_topic, _, _, _ = read_all(path)
    k = 33
    outputs, _ = synthetic_step(k, DT_NS * 1e-9)
    tf = {t["child_frame_id"]: t for t in json.loads(by_topic["/tf"][k].data)["transforms"]}
    x = 20.0 * k * 0.01
    w2 = tf["wheelset2"]
    assert w2["translation"]["x"] == pytest.approx(x + 6.2)
    assert w2["translation"]["y"] == pytest.approx(outputs[14])
    assert w2["translation"]["z"] == pytest.approx(0.46 + outputs[13])
    q = w2["rotation"]
    expected = Rotation.from_euler("ZYX", [outputs[16], 0.0, outputs[15]]).as_quat()
    assert [q[c] for c in "xyzw"] == pytest.approx(expected.tolist(), abs=1e-15)
    cb = tf["carbody"]["rotation"]
    expected = Rotation.from_euler("ZYX", [0.0, outputs[2], outputs[1]]).as_quat()
    assert [cb[c] for c in "xyzw"] == pytest.approx(expected.tolist(), abs=1e-15)
    assert tf["bogie1"]["translation"]["x"] == pytest.approx(x + 7.5)


def test_quaternions_match_scipy_for_large_angles() -> None:
    rng = np.random.default_rng(3)
    roll, pitch, yaw = rng.uniform(-2.0, 2.0, (3, 7))
    expected = Rotation.from_euler("ZYX", np.column_stack((yaw, pitch, roll))).as_quat().T
    np.testing.assert_allclose(quaternions(roll, pitch, yaw), expected, atol=1e-15)
    frames = VehicleFrames((8.8, 6.2, -6.2, -8.8))
    outputs = np.zeros(75)
    outputs[[1, 2, 4, 5, 7, 8, 11, 12, 15, 16, 19, 20, 23, 24]] = rng.uniform(-1, 1, 14)
    frames.update(outputs, 0.0)
    rolls = outputs[[1, 4, 7, 11, 15, 19, 23]]
    pitches = np.r_[outputs[[2, 5, 8]], np.zeros(4)]
    yaws = np.r_[np.zeros(3), outputs[[12, 16, 20, 24]]]
    np.testing.assert_allclose(frames.rotation, quaternions(rolls, pitches, yaws), atol=1e-15)


def test_metadata_records(recorded: tuple[Path, int]) -> None:
    path, steps = recorded
    meta = read_json_metadata(path)
    assert meta["versions"] == VERSIONS
    assert meta["scenario"] == SCENARIO
    assert meta["modal"] == MODAL
    assert meta["summary"] == {"status": "ok", "steps": steps}
    assert meta["indices"]["steps"] == steps
    assert meta["indices"]["nadal"]["limit"] == pytest.approx(1.2, abs=0.005)
    with open(path, "rb") as f:
        header = make_reader(f).get_header()
    assert header.profile == "" and header.library.startswith("railcosim/")


def test_fast_append_and_writer_thread_write_the_same_messages(tmp_path: Path) -> None:
    runs = {}
    for name, kwargs in (("public", {"fast_append": False, "background": False}),
                         ("fast", {"fast_append": True, "background": False}),
                         ("thread", {"fast_append": True, "background": True})):
        path = tmp_path / f"{name}.mcap"
        rec = write_run(path, 120, chunk_size=64 * 1024, **kwargs)
        assert rec.fast_append == kwargs["fast_append"]
        rec.close()
        by_topic, summary, _, _ = read_all(path)
        runs[name] = ({t: [(m.log_time, m.sequence, m.data) for m in ms]
                       for t, ms in by_topic.items()}, summary)
    for name in ("fast", "thread"):
        assert runs[name][0] == runs["public"][0]
        a, b = runs[name][1].statistics, runs["public"][1].statistics
        assert (a.message_count, dict(a.channel_message_counts), a.message_start_time,
                a.message_end_time) == (b.message_count, dict(b.channel_message_counts),
                                        b.message_start_time, b.message_end_time)
    # the chunk message indexes of the fast path point at the right records
    with open(tmp_path / "fast.mcap", "rb") as f:
        reader = make_reader(f)
        assert len(reader.get_summary().chunk_indexes) > 3
        in_time_order = [(c.topic, m.log_time) for _, c, m in reader.iter_messages()]
    assert len(in_time_order) == 120 * len(TOPICS)
    assert [t for _, t in in_time_order] == sorted(t for _, t in in_time_order)


def test_recorder_rejects_bad_steps_and_closes_once(tmp_path: Path) -> None:
    rec = write_run(tmp_path / "r.mcap", 3, background=False)
    outputs, contact = synthetic_step(3)
    with pytest.raises(ValueError, match="increase"):
        rec.record_step(3, 2 * DT_NS, outputs, contact, cosim_of(3))
    with pytest.raises(ValueError, match="keys changed"):
        rec.record_step(3, 3 * DT_NS, outputs, contact, {"exchange_rtt_us": 1.0})
    with pytest.raises(ValueError, match="shape"):
        rec.record_step(3, 3 * DT_NS, outputs[:25], contact, cosim_of(3))
    rec.close()
    rec.close()  # idempotent
    assert rec.closed and rec.message_count == 3 * len(TOPICS)
    with pytest.raises(RuntimeError):
        rec.record_step(4, 4 * DT_NS, outputs, contact, cosim_of(4))
    other = write_run(tmp_path / "s.mcap", 0)
    with pytest.raises(ValueError, match="number"):
        other.record_step(0, 0, outputs, contact, {"note": "text"})
    other.close()


def test_metadata_of_types_json_lacks_is_recorded_as_text(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    scenario = {**SCENARIO, "vehicle": {"fmu": Path("/x/vehicle.fmu"), "n": np.int64(3)}}
    Recorder(path, scenario=scenario, modal={}, versions={}).close()
    assert read_json_metadata(path)["scenario"]["vehicle"] == {"fmu": "/x/vehicle.fmu", "n": 3}


def test_context_manager_finishes_an_aborted_run(tmp_path: Path) -> None:
    path = tmp_path / "aborted.mcap"
    with pytest.raises(ZeroDivisionError), write_run(path, 5):
        raise ZeroDivisionError
    meta = read_json_metadata(path)
    assert meta["summary"]["status"] == "aborted"
    by_topic, _, _, _ = read_all(path)
    assert all(len(by_topic[t]) == 5 for t in TOPICS)


def test_index_calculator_from_the_scenario(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    rec = Recorder(path, scenario=SCENARIO, modal={}, versions={})
    assert rec.indices.dt_s == pytest.approx(0.01) and rec.indices.speed_mps == pytest.approx(20.0)
    outputs, contact = synthetic_step(0)
    rec.record_step(0, 0, outputs, contact, {})  # static loads from this first step
    rec.close()
    by_topic, _, _, _ = read_all(path)
    first = json.loads(by_topic["/indices"][0].data)
    p0 = contact.normal_force_N[2].sum()
    assert first["wheelset3"]["sum_y_limit"] == pytest.approx(10e3 + p0 / 3)
    assert first["wheelset3"]["left"]["delta_q_over_q"] == 0.0
    assert by_topic["/cosim/step"][0].data == b'{"step":0,"time":0.0}'
    with pytest.raises(ValueError, match="communication_step_s"):
        Recorder(tmp_path / "e.mcap", scenario={}, modal={}, versions={})


def steps_in(path: Path) -> int:
    by_topic, _, _, _ = read_all(path)
    counts = {len(by_topic[t]) for t in TOPICS}
    assert len(counts) == 1, "every recovered step has all its topics"
    return counts.pop()


def test_recover_a_part_file_truncated_mid_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    steps = 300  # 3 s at 10 ms; flushed after step 0, then every 0.5 s
    rec = write_run(path, steps, flush_every_s=0.5, background=False)
    size_before_last_chunk = rec.part_path.stat().st_size  # steps 0..250 are on disk
    rec.flush()  # as if the run got here, then was killed while writing the next chunk
    data = rec.part_path.read_bytes()
    rec.close()
    full = tmp_path / "full.part"
    full.write_bytes(data)
    recovered_full = tmp_path / "full.mcap"
    assert recover(full, recovered_full) == steps * len(TOPICS)
    assert steps_in(recovered_full) == steps

    # cut the file inside its last chunk: that chunk is lost, every earlier one is kept
    cut = tmp_path / "cut.part"
    cut.write_bytes(data[: (size_before_last_chunk + len(data)) // 2])
    out = tmp_path / "cut.mcap"
    n = recover(cut, out)
    assert n == 251 * len(TOPICS)  # all but the last 0.5 s
    assert steps_in(out) == 251
    meta = read_json_metadata(out)
    assert meta["versions"] == VERSIONS and meta["scenario"] == SCENARIO
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == n
    assert summary.chunk_indexes


def test_recover_keeps_the_first_step_flushed_at_once(tmp_path: Path) -> None:
    # the first step is flushed immediately, so schemas and channels are on disk from the start
    rec = write_run(tmp_path / "early.mcap", 3, background=False)
    part = tmp_path / "early.part"
    part.write_bytes(rec.part_path.read_bytes())
    rec.close()
    out = tmp_path / "early-recovered.mcap"
    assert recover(part, out) == len(TOPICS)
    assert read_json_metadata(out)["versions"] == VERSIONS
    header_only = tmp_path / "header.part"
    header_only.write_bytes(part.read_bytes()[:200])
    assert recover(header_only, tmp_path / "header.mcap") == 0


CHILD = textwrap.dedent("""
    import sys
    from pathlib import Path
    import numpy as np
    from orchestrator.indices import IndexCalculator
    from orchestrator.recording import Recorder
    from orchestrator.recording_bench import STATIC_WHEEL_LOAD_N, synthetic_step

    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), STATIC_WHEEL_LOAD_N))
    rec = Recorder(Path(sys.argv[1]), scenario={}, modal={}, versions={"child": "1"},
                   index_calculator=calc)
    data = [synthetic_step(k) for k in range(100)]
    cosim = {"exchange_rtt_us": 1.0}
    k = 0
    while True:  # 1 ms steps until killed; report progress
        outputs, contact = data[k % 100]
        rec.record_step(k, k * 1_000_000, outputs, contact, cosim)
        k += 1
        if k % 100 == 0:
            print(k, flush=True)
""")


@pytest.mark.integration
def test_recover_after_kill_9_loses_at_most_about_a_second(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                             text=True, env=env)
    recorded = 0
    deadline = time.monotonic() + 120.0
    try:
        assert child.stdout is not None
        for line in child.stdout:
            recorded = int(line)
            if recorded >= 3500 or time.monotonic() > deadline:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    assert recorded >= 3500, "the child did not record 3.5 s in time"
    part = path.with_suffix(".mcap.part")
    assert part.exists() and not path.exists()
    out = tmp_path / "recovered.mcap"
    n = recover(part, out)
    steps = steps_in(out)
    assert n == steps * len(TOPICS)
    # flushed every 1 s of sim time; the writer thread may hold up to 8 batches of 32 steps
    assert steps >= recorded - 1000 - 8 * 32 - 100


FOXGLOVE_FIELDS = {  # CONVENTIONS.md §2.3 (@foxglove/schemas 2.1.0)
    "foxglove.FrameTransforms": ["transforms"],
    "foxglove.FrameTransform": ["timestamp", "parent_frame_id", "child_frame_id", "translation",
                                "rotation"],
    "foxglove.SceneUpdate": ["deletions", "entities"],
    "foxglove.SceneEntity": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                             "arrows", "cubes", "spheres", "cylinders", "lines", "triangles",
                             "texts", "models"],
    "foxglove.SceneEntityDeletion": ["timestamp", "type", "id"],
    "foxglove.CubePrimitive": ["pose", "size", "color"],
    "foxglove.SpherePrimitive": ["pose", "size", "color"],
    "foxglove.CylinderPrimitive": ["pose", "size", "bottom_scale", "top_scale", "color"],
    "foxglove.ArrowPrimitive": ["pose", "shaft_length", "shaft_diameter", "head_length",
                                "head_diameter", "color"],
    "foxglove.LinePrimitive": ["type", "pose", "thickness", "scale_invariant", "points", "color",
                               "colors", "indices"],
    "foxglove.TextPrimitive": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"],
    "foxglove.ModelPrimitive": ["pose", "scale", "color", "override_color", "url", "media_type",
                                "data"],
    "foxglove.TriangleListPrimitive": ["pose", "points", "color", "colors", "indices"],
    "foxglove.Pose": ["position", "orientation"],
    "foxglove.Vector3": ["x", "y", "z"],
    "foxglove.Point3": ["x", "y", "z"],
    "foxglove.Quaternion": ["x", "y", "z", "w"],
    "foxglove.Color": ["r", "g", "b", "a"],
    "foxglove.KeyValuePair": ["key", "value"],
}


def _objects(node: Any) -> list[dict[str, Any]]:
    found = []
    if isinstance(node, dict):
        if "properties" in node:
            found.append(node)
        for value in node.values():
            found += _objects(value)
    elif isinstance(node, list):
        for value in node:
            found += _objects(value)
    return found


@pytest.mark.parametrize("name", [schemas.FRAME_TRANSFORMS, schemas.SCENE_UPDATE])
def test_foxglove_schema_files_have_every_listed_field_required(name: str) -> None:
    doc = schemas.foxglove_schema(name)
    jsonschema.Draft202012Validator.check_schema(doc)
    assert doc["title"] == name and doc["type"] == "object"
    seen = set()
    for obj in _objects(doc):
        title = obj.get("title")
        if title in ("time", "duration"):  # nested time objects list no required fields
            assert set(obj["properties"]) == {"sec", "nsec"} and "required" not in obj
            continue
        assert list(obj["properties"]) == FOXGLOVE_FIELDS[title], title
        assert obj["required"] == FOXGLOVE_FIELDS[title], title
        seen.add(title)
    assert name in seen
    for obj in _objects(doc):
        if obj.get("title") == "foxglove.ModelPrimitive":
            data = obj["properties"]["data"]
            assert (data["type"], data["contentEncoding"]) == ("string", "base64")


def test_custom_schemas_are_valid_and_name_their_units() -> None:
    for schema in (schemas.vehicle_body_schema(), schemas.vehicle_wheelset_schema(),
                   schemas.contact_schema(), schemas.track_irregularity_schema(),
                   schemas.cosim_step_schema(["exchange_rtt_us", "iterations"]),
                   schemas.indices_schema()):
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["title"].startswith("railcosim.")
        for obj in _objects(schema):
            for key, prop in obj["properties"].items():
                if prop.get("type") == ["number", "null"]:
                    assert prop["description"].endswith("]"), (schema["title"], key)
    cosim = schemas.cosim_step_schema(["exchange_rtt_us", "fmu_step_s", "iterations"])
    assert "[µs]" in cosim["properties"]["exchange_rtt_us"]["description"]
    assert "[s]" in cosim["properties"]["fmu_step_s"]["description"]


def test_writer_thread_errors_reach_the_caller() -> None:
    from orchestrator.write_thread import ThreadSink

    class Failing:
        def append(self, log_time: int, sequence: int, messages: Any) -> None:
            raise OSError("disk full")

        def flush(self) -> None:
            pass

    sink = ThreadSink(Failing(), Failing(), 10**9, batch_steps=1, max_batches=1)  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="writer thread failed") as info:
        for k in range(1000):
            sink.append(k, k, [(1, b"{}")])
            time.sleep(0.001)
    assert isinstance(info.value.__cause__, OSError)
    with pytest.raises(RuntimeError):
        sink.close()


def test_json_template_fills_slots_and_keeps_constants() -> None:
    from orchestrator.jsontemplate import JsonTemplate, Slot, number_tokens

    tokens = [*number_tokens(np.array([1.5, np.nan, -2e-20])), b'{"sec":1,"nsec":5}']
    t = JsonTemplate({"a": Slot(0), "b": [Slot(1), {"c": Slot(2)}], "k": "100 %", "n": 0.25})
    assert json.loads(t.fill(tokens)) == {"a": 1.5, "b": [None, {"c": -2e-20}], "k": "100 %",
                                          "n": 0.25}
    assert t.slot_indices == (0, 1, 2)
    stamps = JsonTemplate({"x": {"timestamp": Slot(3)}, "y": [{"timestamp": Slot(3)}]})
    assert json.loads(stamps.fill(tokens))["y"][0]["timestamp"] == {"sec": 1, "nsec": 5}
    assert JsonTemplate({"only": "constant"}).fill(tokens) == b'{"only":"constant"}'


def test_non_finite_values_are_recorded_as_null(tmp_path: Path) -> None:
    path = tmp_path / "diverged.mcap"
    rec = write_run(path, 2, background=False)
    outputs, contact = synthetic_step(2)
    outputs[0] = np.nan
    contact.normal_force_N[0, 0] = np.inf
    rec.record_step(2, 2 * DT_NS, outputs, contact, cosim_of(2))
    rec.close()
    by_topic, _, schema_of, _ = read_all(path)
    body = json.loads(by_topic["/vehicle/carbody"][2].data)
    wheel = json.loads(by_topic["/contact/wheelset1"][2].data)["left"]
    assert body["z"] is None and wheel["normal_force"] is None
    jsonschema.validate(body, json.loads(schema_of["/vehicle/carbody"].data))
