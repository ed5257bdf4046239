"""The track service over Zenoh: in-process, several runs, bad messages, its own process."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from track_service.launch import service_process
from track_service.physics.contact import RAIL_WEIGHTS
from track_service.result import ARRAY_FIELDS, BOOL_FIELDS, ContactResult
from track_service.transport import keys
from track_service.transport import protocol as p
from track_service.transport.client import (
    TrackClient,
    TrackServiceError,
    TrackServiceTimeout,
    rail_weights_of,
)
from track_service.transport.service import TrackService
from track_service.transport.zenoh_config import build_config, open_session

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
H_NS = 1_000_000  # 1 ms communication step
TIMEOUT_S = 2.0


# ---------------------------------------------------------------- helpers


class FakeModel:
    """Stands in for TrackModel where the physics does not matter (error paths)."""

    def __init__(self, config: dict[str, Any]) -> None:
        if "gain" not in config:
            raise ValueError("missing key 'gain'")
        self.gain = float(config["gain"])
        self.nan_at_step = config.get("nan_at_step")

    def evaluate(
        self, step: int, time_s: float, end_time_s: float, displacement: Any, velocity: Any
    ) -> ContactResult:
        arrays = {name: np.full(shape, self.gain * time_s) for name, shape in ARRAY_FIELDS.items()}
        arrays["in_contact"] = np.ones((4, 2), dtype=bool)
        arrays["generalized_force"] = -self.gain * displacement - velocity
        if step == self.nan_at_step:
            arrays["stiffness_jacobian"][1, 2, 3] = np.nan
        return ContactResult(step=step, time_s=time_s, end_time_s=end_time_s, **arrays)


def real_model() -> Any:
    return pytest.importorskip(
        "track_service.physics.model", reason="track_service.physics.model not written yet"
    )


def model_config(speed_mps: float = 8.33, amplitude_m: float = 0.01) -> dict[str, Any]:
    """A configuration of the real model: a vertical sine under both rails."""
    return {
        "speed_mps": speed_mps,
        "track": {"vertical": {"amplitude_m": amplitude_m, "wavelength_m": 10.0}},
        "contact": {},
    }


def states(n: int, seed: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Small wheelset motions (z, y, roll, yaw) of the size seen in a run."""
    rng = np.random.default_rng(seed)
    scale = np.array([1e-4, 2e-3, 1e-4, 1e-3])
    for _ in range(n):
        yield rng.standard_normal((4, 4)) * scale, rng.standard_normal((4, 4)) * scale * 10


def assert_bitwise_equal(got: ContactResult, want: ContactResult) -> None:
    assert (got.step, got.time_s, got.end_time_s) == (want.step, want.time_s, want.end_time_s)
    for name in ARRAY_FIELDS:
        dtype = bool if name in BOOL_FIELDS else np.float64
        g = np.asarray(getattr(got, name))
        w = np.asarray(getattr(want, name), dtype=dtype)
        assert g.dtype == dtype and g.tobytes() == w.tobytes(), name


class RawPeer:
    """Sends hand-made bytes to a run's request key and collects what comes back."""

    def __init__(self, session: zenoh.Session, run_id: str) -> None:
        self.run_id = run_id
        self.session = session
        self.replies: queue.Queue[bytes] = queue.Queue()
        self.sub = session.declare_subscriber(
            keys.contact_reply_key(run_id), lambda s: self.replies.put(s.payload.to_bytes())
        )
        self.encoder = p.ContactRequestEncoder(run_id)

    def send(self, payload: bytes) -> bytes:
        self.session.put(keys.contact_request_key(self.run_id), payload)
        return self.replies.get(timeout=TIMEOUT_S)

    def request(self, step: int, seq: int = 1, **overrides: Any) -> bytes:
        zeros = np.zeros((4, 4))
        data = bytes(self.encoder.encode(step, step * H_NS, (step + 1) * H_NS, seq, zeros, zeros))
        return patch(data, **overrides) if overrides else data

    def error(self, payload: bytes) -> p.ErrorReply:
        reply = self.send(payload)
        return p.decode_error(reply, self.run_id)

    def ok(self, step: int, seq: int = 1) -> ContactResult:
        header, result = p.decode_contact_reply(self.send(self.request(step, seq)), self.run_id)
        assert header.seq == seq
        return result


def patch(data: bytes, **fields: Any) -> bytes:
    names = ("magic", "version", "kind", "digest", "step", "time", "end", "seq", "size")
    values = dict(zip(names, p.HEADER.unpack_from(data), strict=True))
    values.update(fields)
    return p.HEADER.pack(*values.values()) + data[p.HEADER_SIZE :]


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    s = open_session(build_config())  # in-process: no listener, no scouting
    yield s
    s.close()


@pytest.fixture(params=[0.0, 0.02], ids=["on-zenohs-thread", "busy-waiting"])
def fake_service(session: zenoh.Session, request: pytest.FixtureRequest) -> Iterator[TrackService]:
    """Both ways a service takes requests answer alike (track_service/transport/inbox.py)."""
    with TrackService(session, None, model_factory=FakeModel, busy_wait_s=request.param) as service:
        yield service


# ---------------------------------------------------------------- in process, real model


def test_in_process_matches_direct_evaluate_bitwise(session: zenoh.Session) -> None:
    model = real_model()
    config = model_config()
    direct = model.TrackModel.from_config(config)
    irregularities: queue.Queue[bytes] = queue.Queue()
    sub = session.declare_subscriber(
        keys.irregularity_key("run-1"), lambda s: irregularities.put(s.payload.to_bytes())
    )
    with TrackService(session), TrackClient(session, "run-1", TIMEOUT_S) as client:
        client.wait_until_alive(TIMEOUT_S)
        info = client.configure(config)
        # protocol 2: what the contact depends on, relative to the rail or absolute, per DOF
        assert info["rail_weights"] == [list(row) for row in RAIL_WEIGHTS]
        assert client.rail_weights.tolist() == info["rail_weights"]
        for step, (disp, vel) in enumerate(states(40, seed=1)):
            t0, t1 = step * H_NS, (step + 1) * H_NS
            got = client.contact(step, t0, t1, disp, vel)
            want = direct.evaluate(step, p.ns_to_s(t0), p.ns_to_s(t1), disp, vel)
            assert_bitwise_equal(got, want)
            irr = p.decode_irregularity(irregularities.get(timeout=TIMEOUT_S), "run-1")
            assert irr.header.step == step
            assert irr.irregularity_m.tobytes() == want.irregularity_m.tobytes()
            if step % 10 == 9:  # iterative coupling: the same step again with a new state
                disp2, vel2 = disp * 1.5, vel * 0.5
                again = client.contact(step, t0, t1, disp2, vel2)
                assert_bitwise_equal(again, direct.evaluate(step, p.ns_to_s(t0), p.ns_to_s(t1), disp2, vel2))
                irregularities.get(timeout=TIMEOUT_S)
    sub.undeclare()


@pytest.mark.parametrize("weights", [None, [[1, 1, 1, 1]], [[1, 1, 1, 1], [1, 1, 1, 0.5]], "x"])
def test_a_configure_reply_without_sound_rail_weights_is_refused(weights: object) -> None:
    info = {"run_id": "r"} if weights is None else {"run_id": "r", "rail_weights": weights}
    with pytest.raises(TrackServiceError, match="malformed configure reply: rail_weights must be 2 lists"):
        rail_weights_of(info)


def test_the_orchestrators_call_sequence_is_served(session: zenoh.Session) -> None:
    """Initial query with H = 0, step 0, then iterative look-aheads of step n+1, repeated."""
    model = real_model()
    config = model_config()
    direct = model.TrackModel.from_config(config)
    calls = [(0, 0, 0), (0, 0, H_NS)]
    for n in range(1, 6):
        calls += [(n, n * H_NS, (n + 1) * H_NS)] * 3
    with TrackService(session, ["seq-run"]), TrackClient(session, "seq-run", TIMEOUT_S) as client:
        client.wait_until_alive(TIMEOUT_S)
        client.configure(config)
        for (step, t0, t1), (disp, vel) in zip(calls, states(len(calls), seed=4), strict=True):
            got = client.contact(step, t0, t1, disp, vel)
            assert_bitwise_equal(got, direct.evaluate(step, p.ns_to_s(t0), p.ns_to_s(t1), disp, vel))


def test_a_prepared_step_is_the_same_step_and_a_wrong_guess_is_ignored() -> None:
    """TrackModel.prepare (the service computes the next step's track while the vehicle steps)."""
    model = real_model()
    fresh = model.TrackModel.from_config(model_config())
    prepared = model.TrackModel.from_config(model_config())
    for step, (disp, vel) in enumerate(states(6, seed=5)):
        t0, t1 = p.ns_to_s(step * H_NS), p.ns_to_s((step + 1) * H_NS)
        if step % 2:
            prepared.prepare(t0, t1)  # the right guess
        else:
            prepared.prepare(t1, p.ns_to_s((step + 3) * H_NS))  # a wrong one
        want = fresh.evaluate(step, t0, t1, disp, vel)
        assert_bitwise_equal(prepared.evaluate(step, t0, t1, disp, vel), want)


def test_second_run_is_never_answered_with_the_first_runs_data(session: zenoh.Session) -> None:
    model = real_model()
    configs = {"run-a": model_config(8.33, 0.01), "run-b": model_config(20.0, 0.004)}
    direct = {run: model.TrackModel.from_config(cfg) for run, cfg in configs.items()}
    seen: dict[str, list[bytes]] = {"run-a": [], "run-b": []}
    monitors = [
        session.declare_subscriber(
            keys.contact_reply_key(run), lambda s, run=run: seen[run].append(s.payload.to_bytes())
        )
        for run in configs
    ]
    with TrackService(session):
        clients = {run: TrackClient(session, run, TIMEOUT_S) for run in configs}
        for run, client in clients.items():
            client.wait_until_alive(TIMEOUT_S)
            client.configure(configs[run])
        for step, (disp, vel) in enumerate(states(20, seed=2)):
            t0, t1 = step * H_NS, (step + 1) * H_NS
            results = {}
            for run, client in clients.items():  # interleaved, same state, different tracks
                results[run] = client.contact(step, t0, t1, disp, vel)
                want = direct[run].evaluate(step, p.ns_to_s(t0), p.ns_to_s(t1), disp, vel)
                assert_bitwise_equal(results[run], want)
            if step > 0:
                assert not np.array_equal(results["run-a"].rail_offset, results["run-b"].rail_offset)
        for client in clients.values():
            client.close()
    # the monitors' callbacks run on zenoh-python's callback thread, behind the exchange
    deadline = time.monotonic() + TIMEOUT_S
    while any(len(m) < 20 for m in seen.values()) and time.monotonic() < deadline:
        time.sleep(0.01)
    for sub in monitors:
        sub.undeclare()
    for run, messages in seen.items():
        assert len(messages) == 20
        other = "run-b" if run == "run-a" else "run-a"
        for data in messages:
            p.decode_contact_reply(data, run)  # carries this run's digest ...
            with pytest.raises(p.RunIdMismatchError):
                p.decode_contact_reply(data, other)  # ... and not the other's


def test_service_for_listed_runs_ignores_others(session: zenoh.Session) -> None:
    with TrackService(session, ["run-a"], model_factory=FakeModel) as service:
        assert service.patterns == ["run-a"]
        with TrackClient(session, "run-b", TIMEOUT_S) as other:
            with pytest.raises(TrackServiceTimeout, match=r"became alive within 0\.3 s"):
                other.wait_until_alive(0.3)
            with pytest.raises(TrackServiceError, match="no track service serves run 'run-b'"):
                other.configure({"gain": 1.0})
        with TrackClient(session, "run-a", TIMEOUT_S) as mine:
            mine.wait_until_alive(TIMEOUT_S)
            mine.configure({"gain": 1.0})
            mine.contact(0, 0, H_NS, np.zeros((4, 4)), np.zeros((4, 4)))


def test_finished_runs_are_forgotten_when_another_run_is_configured(
    session: zenoh.Session, fake_service: TrackService
) -> None:
    zeros = np.zeros((4, 4))
    with TrackClient(session, "live-run", TIMEOUT_S) as live:
        live.wait_until_alive(TIMEOUT_S)
        live.configure({"gain": 1.0})
        with TrackClient(session, "old-run", TIMEOUT_S) as old:
            old.configure({"gain": 1.0})
            old.contact(0, 0, H_NS, zeros, zeros)
            assert fake_service.configured_runs == ["live-run", "old-run"]
        with TrackClient(session, "new-run", TIMEOUT_S) as new:  # old-run's client is gone
            new.configure({"gain": 1.0})
            assert fake_service.configured_runs == ["live-run", "new-run"]
            live.contact(0, 0, H_NS, zeros, zeros)  # a run still listened to is kept
            new.contact(0, 0, H_NS, zeros, zeros)


# ---------------------------------------------------------------- bad messages


def test_each_bad_message_gets_its_error_and_the_service_keeps_serving(
    session: zenoh.Session, fake_service: TrackService
) -> None:
    peer = RawPeer(session, "run-x")
    # Not configured yet.
    err = peer.error(peer.request(0, seq=5))
    assert err.code is p.ErrorCode.NOT_CONFIGURED and "not configured" in err.message
    assert err.header.seq == 5 and err.header.step == 0  # echoed, so the caller can match it

    # the client stays open: the run lives as long as its client's liveliness token
    client = TrackClient(session, "run-x", TIMEOUT_S)
    client.wait_until_alive(TIMEOUT_S)
    client.configure({"gain": 2.0})
    peer.ok(0)

    good = peer.request(1)
    nan_state = bytearray(good)
    nan_state[p.HEADER_SIZE + 8 * 5 : p.HEADER_SIZE + 8 * 6] = np.float64(np.nan).tobytes()
    cases: list[tuple[bytes, p.ErrorCode, str]] = [
        (patch(good, magic=b"JUNK"), p.ErrorCode.BAD_MAGIC, "bad magic"),
        (patch(good, version=99), p.ErrorCode.BAD_VERSION, "version 99"),
        (patch(good, kind=p.Kind.CONTACT_REPLY), p.ErrorCode.BAD_KIND, "expected CONTACT_REQUEST"),
        (patch(good, kind=77), p.ErrorCode.BAD_KIND, "unknown message kind 77"),
        (good[:-16], p.ErrorCode.BAD_SIZE, "header says body of 256 B"),
        (b"x", p.ErrorCode.BAD_SIZE, "shorter than the 48-B header"),
        (bytes(nan_state), p.ErrorCode.NON_FINITE, "'displacement'"),
        (patch(good, digest=p.run_digest("run-y")), p.ErrorCode.RUN_MISMATCH, "not run 'run-x'"),
        (patch(good, end=H_NS - 1), p.ErrorCode.BAD_VALUE, "is before"),
        (peer.request(3), p.ErrorCode.OUT_OF_ORDER, "expected 1 (or 0 again)"),
        (peer.request(1, time=5 * H_NS, end=6 * H_NS), p.ErrorCode.OUT_OF_ORDER, "ended at"),
        (peer.request(0, time=H_NS // 2), p.ErrorCode.OUT_OF_ORDER, "repeat of step 0 at"),
    ]
    for payload, code, text in cases:
        err = peer.error(payload)
        assert err.code is code, (code, err.message)
        assert text in err.message, err.message
        peer.ok(0)  # still serving, and the failed request changed nothing
    peer.ok(1)
    peer.ok(2)
    client.close()


def test_model_failures_are_error_replies_never_forces(
    session: zenoh.Session, fake_service: TrackService
) -> None:
    with TrackClient(session, "run-m", TIMEOUT_S) as client:
        client.wait_until_alive(TIMEOUT_S)
        with pytest.raises(TrackServiceError, match=r"BAD_CONFIG.*missing key 'gain'") as info:
            client.configure({"speed_mps": 3.0})
        assert info.value.code is p.ErrorCode.BAD_CONFIG
        client.configure({"gain": 1.0, "nan_at_step": 1})
        zeros = np.zeros((4, 4))
        client.contact(0, 0, H_NS, zeros, zeros)
        with pytest.raises(TrackServiceError, match="'stiffness_jacobian' has non-finite") as info:
            client.contact(1, H_NS, 2 * H_NS, zeros, zeros)
        assert info.value.code is p.ErrorCode.MODEL_FAILED and info.value.step == 1
        with pytest.raises(TrackServiceError, match="OUT_OF_ORDER") as info:
            client.contact(2, 2 * H_NS, 3 * H_NS, zeros, zeros)  # step 1 was never answered
        client.configure({"gain": 1.0})  # configuring again restarts the run at step 0
        result = client.contact(0, 0, H_NS, zeros + 1.0, zeros)
        assert np.all(result.generalized_force == -1.0)


def test_client_refuses_to_send_non_finite_state(session: zenoh.Session, fake_service: TrackService) -> None:
    with TrackClient(session, "run-n", TIMEOUT_S) as client:
        client.wait_until_alive(TIMEOUT_S)
        client.configure({"gain": 1.0})
        bad = np.zeros((4, 4))
        bad[3, 1] = np.inf
        with pytest.raises(p.NonFiniteError, match="'velocity'"):
            client.contact(0, 0, H_NS, np.zeros((4, 4)), bad)
        client.contact(0, 0, H_NS, np.zeros((4, 4)), np.zeros((4, 4)))


def test_timeout_when_the_service_stops_answering(session: zenoh.Session) -> None:
    service = TrackService(session, None, model_factory=FakeModel)
    with TrackClient(session, "run-t", timeout_s=0.3) as client:
        client.wait_until_alive(TIMEOUT_S)
        client.configure({"gain": 1.0})
        client.contact(0, 0, H_NS, np.zeros((4, 4)), np.zeros((4, 4)))
        service.close()
        start = time.monotonic()
        with pytest.raises(TrackServiceTimeout, match=r"stopped answering.*step 1 after 0.3 s"):
            client.contact(1, H_NS, 2 * H_NS, np.zeros((4, 4)), np.zeros((4, 4)))
        assert time.monotonic() - start < 2.0


# ---------------------------------------------------------------- its own process


def own_process(*args: str) -> contextlib.AbstractContextManager[tuple[str, subprocess.Popen[str]]]:
    """(endpoint, process) of a track service of its own, this tree's, once it listens."""
    env = dict(os.environ, PYTHONPATH=str(REPO), RUST_LOG="error")
    return service_process(args, env=env, cwd=str(REPO))


def stop_on(proc: subprocess.Popen[str], sig: signal.Signals) -> None:
    # the service stops at the signal by itself (a bounded wait, not a timing: this machine is
    # shared, and how fast is the bench's business)
    proc.send_signal(sig)
    rc = proc.wait(timeout=10)
    assert rc == 0
    assert "stopped" in proc.stdout.read()  # type: ignore[union-attr]


def test_service_in_its_own_process_and_sigint_stops_it() -> None:
    model = real_model()
    with own_process() as (endpoint, proc):
        config = model_config()
        direct = model.TrackModel.from_config(config)
        with (
            open_session(build_config(connect=[endpoint])) as session,
            TrackClient(session, "proc-run", TIMEOUT_S) as client,
        ):
            client.wait_until_alive(10.0)
            client.configure(config)
            for step, (disp, vel) in enumerate(states(10, seed=3)):
                t0, t1 = step * H_NS, (step + 1) * H_NS
                got = client.contact(step, t0, t1, disp, vel)
                assert_bitwise_equal(got, direct.evaluate(step, p.ns_to_s(t0), p.ns_to_s(t1), disp, vel))
        stop_on(proc, signal.SIGINT)


def test_sigterm_stops_the_service_process_and_its_token_goes() -> None:
    # The watcher is a peer: a connect-only session defaults to client mode, and a client whose
    # only link is the peer that closes can miss that peer's last DELETE (seen 2 of 5 times).
    with own_process("--run-id", "term-run") as (endpoint, proc):
        watcher = build_config(connect=[endpoint])
        watcher.insert_json5("mode", '"peer"')
        with (
            open_session(watcher) as session,
            TrackClient(session, "term-run", TIMEOUT_S) as client,
        ):
            client.wait_until_alive(10.0)
            gone: queue.Queue[zenoh.SampleKind] = queue.Queue()
            watch = session.liveliness().declare_subscriber(
                keys.alive_key("term-run"), lambda s: gone.put(s.kind)
            )
            stop_on(proc, signal.SIGTERM)
            assert gone.get(timeout=TIMEOUT_S) == zenoh.SampleKind.DELETE
            watch.undeclare()


def test_a_run_goes_on_at_its_step_after_configure_and_through_a_restart_of_its_service(
    session: zenoh.Session,
) -> None:
    """A run resumed at step 7 starts there; a new, unconfigured service in its place is
    configured again and asked the step again (docs/reliability.md)."""
    zeros = np.zeros((4, 4))
    first = TrackService(session, None, model_factory=FakeModel)
    with TrackClient(session, "run-r", TIMEOUT_S) as client:
        client.wait_until_alive(TIMEOUT_S)
        client.configure({"gain": 2.0})
        client.contact(7, 7 * H_NS, 8 * H_NS, zeros, zeros)  # any first step after configure
        client.contact(8, 8 * H_NS, 9 * H_NS, zeros, zeros)
        with pytest.raises(TrackServiceError, match="OUT_OF_ORDER"):
            client.contact(10, 10 * H_NS, 11 * H_NS, zeros, zeros)  # then in order, as before
        first.close()
        with TrackService(session, None, model_factory=FakeModel):  # knows nothing of the run
            result = client.contact(9, 9 * H_NS, 10 * H_NS, zeros + 1.0, zeros)
        assert client.restarts == 1
        assert np.all(result.generalized_force == -2.0)  # the run's own configuration, again
