"""The track service: serves contact evaluations for one or many runs over Zenoh.

Exchange (docs/protocol.md): configure once per run with get/queryable on `…/track/configure`;
then per step, the orchestrator publishes a contact request on `…/track/contact/request` and the
service publishes the reply (or an error) on `…/track/contact/reply`, then the irregularity on
`…/track/irregularity`. Pub/sub was measured faster than get/queryable for this lock-step pattern
(docs/protocol.md, "Why pub/sub"); correlation is the request's step and seq, echoed in the reply.

Every request is checked; anything wrong gets an error reply that says what, and the service
keeps serving. It never answers with a force it could not compute for exactly the state asked.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import zenoh

from track_service.result import ARRAY_FIELDS, FIELD_SLICES, ContactResult
from track_service.transport import keys
from track_service.transport import protocol as p
from track_service.transport.inbox import BusyServer, on_delivering_thread
from track_service.transport.limits import BucketsByKey, ServiceLimits, TokenBucket, lower_priority
from track_service.transport.zenoh_config import MatchingFlag, has_matching

if TYPE_CHECKING:  # secure mode's modules (and `cryptography`) load only when it is used
    from track_service.transport.security.run_auth import RunKeys, ServiceAuthenticator

log = logging.getLogger(__name__)

# Reliable and never dropped: a lost request or reply would stall the lock-step until timeout.
CONGESTION = zenoh.CongestionControl.BLOCK
_IRREGULARITY, _IRREGULARITY_SHAPE = FIELD_SLICES["irregularity_m"], ARRAY_FIELDS["irregularity_m"]


class ContactModel(Protocol):
    """What the service serves: the physics (TrackModel) or a stand-in a test gives it."""

    def evaluate(
        self,
        step: int,
        time_s: float,
        end_time_s: float,
        displacement: np.ndarray,
        velocity: np.ndarray,
    ) -> ContactResult: ...


@runtime_checkable
class BufferedContactModel(ContactModel, Protocol):
    """A model that writes its result straight into the reply's buffer (no ContactResult made)
    and computes the next step's track ahead, while the vehicle steps (TrackModel)."""

    def evaluate_into(
        self,
        time_s: float,
        end_time_s: float,
        displacement: np.ndarray,
        velocity: np.ndarray,
        out: np.ndarray,
        in_contact: np.ndarray,
    ) -> None: ...

    def prepare(self, time_s: float, end_time_s: float) -> None: ...


ModelFactory = Callable[[Mapping[str, Any]], ContactModel]


def default_model_factory(config: Mapping[str, Any]) -> ContactModel:
    from track_service.physics.model import TrackModel  # lazy: physics is loaded only when configured

    return TrackModel.from_config(config)


@dataclass
class _Run:
    """What the service knows about one configured run."""

    run_id: str
    model: ContactModel
    reply_pub: zenoh.Publisher
    irregularity_pub: zenoh.Publisher
    reply_encoder: p.ContactReplyEncoder
    irregularity_encoder: p.IrregularityEncoder
    request_reader: p.ContactRequestReader
    bucket: TokenBucket  # the run's rate bound
    malformed: TokenBucket  # ... of its malformed requests
    last_step: int | None = None  # last step answered since configure
    last_time_ns: int = 0
    last_end_time_ns: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)
    irregularity_watch: MatchingFlag | None = None  # anyone subscribed to the irregularity?
    last_active: float = field(default_factory=time.monotonic)  # last request or configure
    in_contact: np.ndarray = field(default_factory=lambda: np.empty((4, 2), dtype=np.bool_))
    keys: RunKeys | None = None  # secure mode: the run's MAC keys from its configure exchange
    # the model as a BufferedContactModel, if it is one (asked once: a protocol's isinstance
    # looks its methods up on every call)
    buffered: BufferedContactModel | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.use(self.model)

    def use(self, model: ContactModel) -> None:
        """Serve the run with `model` (hold `lock` once the run is installed)."""
        self.model = model
        self.buffered = model if isinstance(model, BufferedContactModel) else None

    def order_error(self, step: int, time_ns: int) -> str | None:
        """Why a request may not be answered now, or None. See docs/protocol.md, "Step order"."""
        if self.last_step is None:  # any first step: a run resumed, or after a restart
            return None
        if step == self.last_step:  # iterative coupling re-asks step n with a new state
            if time_ns != self.last_time_ns:
                return (
                    f"repeat of step {step} at time {time_ns} ns, "
                    f"but step {step} was answered at {self.last_time_ns} ns"
                )
            return None
        if step == self.last_step + 1:
            if time_ns != self.last_end_time_ns:
                return (
                    f"step {step} starts at {time_ns} ns, but step {self.last_step} "
                    f"ended at {self.last_end_time_ns} ns"
                )
            return None
        return (
            f"step {step} out of order: last answered step is {self.last_step}, "
            f"expected {self.last_step + 1} (or {self.last_step} again)"
        )

    def reply(
        self, step: int, time_ns: int, end_ns: int, seq: int, displacement: np.ndarray, velocity: np.ndarray
    ) -> tuple[bytearray, np.ndarray]:
        """(the reply, the irregularity under the wheelsets) of an in-order request (hold
        `lock`); raises if the model fails. A model that evaluates into a buffer (TrackModel)
        writes straight into the reply: no ContactResult is made (docs/protocol.md)."""
        time_s, end_s = p.ns_to_s(time_ns), p.ns_to_s(end_ns)
        if self.buffered is not None:
            self.buffered.evaluate_into(
                time_s, end_s, displacement, velocity, self.reply_encoder.body, self.in_contact
            )
            return (
                self.reply_encoder.seal(step, time_ns, end_ns, seq),
                self.reply_encoder.body[_IRREGULARITY].reshape(_IRREGULARITY_SHAPE),
            )
        result = self.model.evaluate(step, time_s, end_s, displacement, velocity)
        if result.step != step:
            raise ValueError(f"model answered step {result.step} for step {step}")
        return self.reply_encoder.encode(result, time_ns, end_ns, seq), result.irregularity_m

    def answered(
        self, payload: bytearray, step: int, time_ns: int, end_ns: int, irregularity_m: np.ndarray
    ) -> None:
        """Send the reply of a step (hold `lock`): note the step, publish the irregularity to
        whoever watches, prepare the next step's track."""
        self.put_reply(payload)
        self.last_step, self.last_time_ns, self.last_end_time_ns = step, time_ns, end_ns
        if self.irregularity_watch is not None and self.irregularity_watch.matching:
            self.irregularity_pub.put(self.irregularity_encoder.encode(step, time_ns, end_ns, irregularity_m))
        if self.buffered is not None:  # the next step, of the same length, while the vehicle steps
            try:
                self.buffered.prepare(p.ns_to_s(end_ns), p.ns_to_s(2 * end_ns - time_ns))
            except Exception:  # only a guess: the next request computes its own track
                log.debug("preparing the step after %d failed", step, exc_info=True)

    def put_reply(self, payload: bytes | bytearray) -> None:
        """Publish a reply; in secure mode with its tag (security/run_auth.py)."""
        if self.keys is None:
            self.reply_pub.put(payload)
        else:
            self.reply_pub.put(payload, attachment=self.keys.reply_tag(payload))


def _echo(data: bytes) -> tuple[int, int, int, int]:
    """Step, times and seq of a request whose header is readable, so its error can be matched."""
    if len(data) >= p.HEADER_SIZE:
        magic, version, _, _, step, time_ns, end_ns, seq, _ = p.HEADER.unpack_from(data)
        if magic == p.MAGIC and version == p.VERSION:
            return step, time_ns, end_ns, seq
    return 0, 0, 0, 0


class TrackService:
    """Serve `run_ids` (None: any run id) on `session` until `close()`.

    Runs inside the caller's process when given the caller's session, or alone in its own
    process (`python -m track_service`). `busy_wait_s` > 0: requests are taken by a thread that
    busy-waits that long after each one (for orchestrators in other processes: lower latency,
    track_service/transport/inbox.py); 0: the delivering thread answers them (for one in this process:
    inside its own `put`, `inbox.on_delivering_thread`). `limits`: what any client may make it
    do (rates, runs, idle time; docs/service-limits.md). Configures are served by a small pool
    of their own, so neither a costly configuration nor a client that never subscribes delays
    another run's configure or steps.
    """

    def __init__(
        self,
        session: zenoh.Session,
        run_ids: list[str] | None = None,
        *,
        model_factory: ModelFactory = default_model_factory,
        match_timeout_s: float = 1.0,
        busy_wait_s: float = 0.0,
        auth: ServiceAuthenticator | None = None,
        limits: ServiceLimits | None = None,
    ) -> None:
        if run_ids is not None and not run_ids:
            raise ValueError("run_ids is empty: pass None to serve any run id")
        self._session = session
        self._model_factory = model_factory
        self._auth = auth  # secure mode: only authenticated orchestrators configure and ask
        self._match_timeout_s = match_timeout_s
        self.limits = limits = limits if limits is not None else ServiceLimits()
        self._runs: dict[str, _Run] = {}
        self._by_request_key: dict[str, _Run] = {}  # a run's request key -> the run (per-step lookup)
        self._lock = threading.Lock()
        self._closed = False
        self._refused = 0  # unauthenticated requests dropped (secure mode)
        self._stopped = threading.Event()
        self._unconfigured = TokenBucket(limits.unconfigured_per_s, limits.unconfigured_burst)
        self._configure_rates = BucketsByKey(
            limits.configures_per_s, limits.configure_burst, limits.configure_buckets
        )
        self._configure_pool = ThreadPoolExecutor(
            limits.configure_workers, "railcosim configure", lower_priority, (limits.configure_nice,)
        )
        # one slot per configure queued or being served
        self._configure_slots = threading.BoundedSemaphore(limits.max_pending_configures)
        # one run's configures one at a time, in order (striped: bounded however many run ids)
        self._configure_locks = [threading.Lock() for _ in range(16)]
        self.patterns = (
            [keys.ANY_RUN] if run_ids is None else list(dict.fromkeys(map(keys.validate_run_id, run_ids)))
        )
        self._declared: list[Any] = []
        if model_factory is default_model_factory:  # compiled before the token goes up, so that
            from track_service.physics.model import warm_up  # a client that sees it is answered in time

            warm_up()
        try:
            # Subscriber and queryable first, token last: a client that sees the token can send.
            for run in self.patterns:
                key = keys.contact_request_key(run)
                self._declared.append(
                    BusyServer(session, key, self._on_contact_request, busy_wait_s)
                    if busy_wait_s > 0
                    else session.declare_subscriber(key, on_delivering_thread(self._on_contact_request))
                )
                self._declared.append(
                    session.declare_queryable(keys.configure_key(run), self._on_configure, complete=True)
                )
            self._tokens = [session.liveliness().declare_token(keys.alive_key(run)) for run in self.patterns]
            # the clients' tokens: a run is forgotten when its last client's token goes
            self._clients_alive: dict[str, int] = {}  # run id -> client tokens seen alive
            self._declared.extend(
                session.liveliness().declare_subscriber(
                    keys.client_alive_key(run), self._on_client_token, history=True
                )
                for run in self.patterns
            )
        except Exception:
            self.close()
            raise
        self._janitor = threading.Thread(target=self._sweep_while_open, name="railcosim forget", daemon=True)
        self._janitor.start()

    # ------------------------------------------------------------ life cycle

    @property
    def configured_runs(self) -> list[str]:
        with self._lock:
            return sorted(self._runs)

    def close(self) -> None:
        """Withdraw the liveliness tokens, then stop serving. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stopped.set()
        for token in getattr(self, "_tokens", []):
            token.undeclare()
        for entity in self._declared:
            entity.undeclare()
        self._configure_pool.shutdown(wait=True, cancel_futures=True)
        with self._lock:
            runs, self._runs = list(self._runs.values()), {}
        for run in runs:
            self._forget(run)

    def _on_client_token(self, sample: zenoh.Sample) -> None:
        try:
            run_id = keys.run_id_from_key(str(sample.key_expr))
        except ValueError:
            return
        gone = None
        with self._lock:
            count = self._clients_alive.get(run_id, 0)
            if sample.kind == zenoh.SampleKind.PUT:
                if count or len(self._clients_alive) < 4 * self.limits.max_runs:  # bounded
                    self._clients_alive[run_id] = count + 1
            elif count <= 1:
                self._clients_alive.pop(run_id, None)
                gone = self._runs.pop(run_id, None)
            else:
                self._clients_alive[run_id] = count - 1
        if gone is not None:
            self._forget(gone)

    def _sweep_while_open(self) -> None:
        interval = min(self.limits.idle_timeout_s / 4.0, 5.0)
        while not self._stopped.wait(interval):
            try:
                self._sweep()
            except Exception:  # the janitor must outlive any one sweep
                log.exception("forgetting finished runs failed")

    def _sweep(self, keep: str | None = None) -> None:
        """Forget the runs (but `keep`) nobody subscribes to any more, or idle for longer than
        `limits.idle_timeout_s` (a wildcard monitor keeps every reply publisher matched)."""
        idle_since = time.monotonic() - self.limits.idle_timeout_s
        with self._lock:
            finished = [
                rid
                for rid, r in self._runs.items()
                if rid != keep and (r.last_active < idle_since or not has_matching(r.reply_pub))
            ]
            stale = [self._runs.pop(rid) for rid in finished]
        for old in stale:
            self._forget(old)

    def _forget(self, run: _Run) -> None:
        with self._lock:
            self._by_request_key = {k: r for k, r in self._by_request_key.items() if r is not run}
        with run.lock:  # let a request being answered finish first
            if run.irregularity_watch is not None:
                run.irregularity_watch.undeclare()
            run.reply_pub.undeclare()
            run.irregularity_pub.undeclare()

    def __enter__(self) -> TrackService:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------ configure (get/queryable)

    def _on_configure(self, query: zenoh.Query) -> None:
        """Zenoh's thread: refuse at once what is over a bound, hand the rest to the pool."""
        try:
            run_id = keys.run_id_from_key(str(query.key_expr))
        except ValueError as exc:  # e.g. a get() on railcosim/*/track/configure
            with query:
                query.reply_err(p.encode_error("", p.ErrorCode.BAD_VALUE, str(exc)))
            return
        refusal = None
        if not self._configure_rates.take(run_id, time.monotonic()):
            rate = self.limits.configures_per_s
            refusal = (p.ErrorCode.RATE_LIMITED, f"run {run_id!r}: more than {rate:g} configures a second")
        elif not self._configure_slots.acquire(blocking=False):
            n = self.limits.max_pending_configures
            refusal = (p.ErrorCode.OVERLOADED, f"{n} configures are waiting already; try again")
        if refusal is not None:
            with query:
                query.reply_err(p.encode_error(run_id, *refusal))
            return
        try:
            self._configure_pool.submit(self._configure, query, run_id)
        except RuntimeError:  # closing: the pool takes nothing more
            self._configure_slots.release()
            with query:
                query.reply_err(p.encode_error(run_id, p.ErrorCode.OVERLOADED, "the service is closing"))

    def _configure(self, query: zenoh.Query, run_id: str) -> None:
        """A pool thread: one configure, in order with the run's others."""
        try:
            with self._configure_locks[hash(run_id) % len(self._configure_locks)], query:
                try:
                    self._configure_run(query, run_id)
                except Exception as exc:  # never leave a configure unanswered
                    log.exception("configure of run %s failed", run_id)
                    msg = f"configure failed: {type(exc).__name__}: {exc}"
                    query.reply_err(p.encode_error(run_id, p.ErrorCode.MODEL_FAILED, msg))
        finally:
            self._configure_slots.release()

    def _configure_run(self, query: zenoh.Query, run_id: str) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        handshake = None
        if self._auth is not None:  # secure mode: who asks is checked before any work
            from track_service.transport.security.run_auth import AuthenticationError

            try:
                handshake = self._auth.accept(run_id, payload, _attachment(query))
            except AuthenticationError as exc:
                log.warning("refused configure of run %s: %s", run_id, exc)
                msg = f"configure of run {run_id!r} refused: {exc}"
                query.reply_err(p.encode_error(run_id, p.ErrorCode.BAD_CONFIG, msg))
                return
        ok, reply = self.answer_configure(run_id, payload)
        if not ok:
            query.reply_err(reply)
            return
        if self._auth is None or handshake is None:
            query.reply(keys.configure_key(run_id), reply)
            return
        attachment, run_keys = self._auth.answer(run_id, *handshake, reply)
        with self._lock:
            run = self._runs.get(run_id)
        if run is None:  # forgotten meanwhile (its client closed): nothing to authenticate
            query.reply_err(p.encode_error(run_id, p.ErrorCode.NOT_CONFIGURED, "the run ended"))
            return
        with run.lock:
            run.keys = run_keys
        log.info("run %s configured by orchestrator %s", run_id, handshake[0])
        query.reply(keys.configure_key(run_id), reply, attachment=attachment)

    def answer_configure(self, run_id: str, payload: bytes) -> tuple[bool, bytes]:
        """(True, the CONFIGURE_REPLY) or (False, the ERROR_REPLY) to a configure request of
        `run_id` (the queryable's work, without the query: tests feed it directly)."""
        try:
            config = p.decode_configure_request(payload, run_id)
        except p.ProtocolError as exc:
            return False, p.encode_error(run_id, exc.code, str(exc), *_echo(payload))
        try:
            model = self._model_factory(config)
        except (ValueError, TypeError, KeyError) as exc:
            msg = f"configuration of run {run_id!r} rejected: {exc}"
            return False, p.encode_error(run_id, p.ErrorCode.BAD_CONFIG, msg)
        except Exception as exc:
            log.exception("model construction failed for run %s", run_id)
            msg = f"model construction failed: {type(exc).__name__}: {exc}"
            return False, p.encode_error(run_id, p.ErrorCode.MODEL_FAILED, msg)
        if isinstance(model, BufferedContactModel):  # the first table off the steps' thread
            try:
                model.prepare(0.0, 0.0)  # the orchestrator's first request: step 0 at t = 0, H = 0
            except Exception:  # only a guess, as after each step
                log.debug("preparing step 0 of run %s failed", run_id, exc_info=True)
        run = self._install(run_id, model)
        if run is None:
            return False, p.encode_error(run_id, p.ErrorCode.OVERLOADED, self._refusal(run_id))
        matched = self._wait_for_reply_subscriber(run)
        from track_service.physics.contact import RAIL_WEIGHTS  # lazy, as the physics is

        info = {
            "run_id": run_id,
            "protocol_version": p.VERSION,
            "reply_subscriber": matched,
            "rail_weights": [list(row) for row in RAIL_WEIGHTS],  # since version 2
        }
        return True, p.encode_configure_reply(run_id, info)

    def serve_request(self, key: str, data: bytes) -> None:
        """Answer one contact request `data` that arrived on `key` (the subscriber's work,
        without the sample: tests feed it directly); never raises."""
        try:
            self._serve(key, data)
        except Exception as exc:  # never let a request go unanswered
            try:
                run_id = keys.run_id_from_key(key)
            except ValueError:
                return
            log.exception("contact request for run %s failed", run_id)
            self._send_error(run_id, p.ErrorCode.MODEL_FAILED, f"{type(exc).__name__}: {exc}", data)

    def _refusal(self, run_id: str) -> str:
        if self._closed:
            return "the service is closing"
        return f"run {run_id!r} refused: the service serves {self.limits.max_runs} runs, its limit max_runs"

    def _install(self, run_id: str, model: ContactModel) -> _Run | None:
        """Configure a run; configuring it again replaces its model and restarts at step 0.
        None if closing or at `limits.max_runs`.

        Runs nobody listens to any more (their orchestrator closed its client) or idle too long
        are forgotten here and by the janitor, so a long-lived service for any run id does not
        grow with every run it served.
        """
        self._sweep(keep=run_id)
        with self._lock:
            if self._closed:
                return None
            run = self._runs.get(run_id)
            if run is None:
                if len(self._runs) >= self.limits.max_runs:
                    return None
                run = _Run(
                    run_id=run_id,
                    model=model,
                    reply_pub=self._session.declare_publisher(
                        keys.contact_reply_key(run_id), congestion_control=CONGESTION, express=True
                    ),
                    # Telemetry only: a slow monitor must not stall the lock-step.
                    irregularity_pub=self._session.declare_publisher(
                        keys.irregularity_key(run_id), express=True
                    ),
                    reply_encoder=p.ContactReplyEncoder(run_id),
                    irregularity_encoder=p.IrregularityEncoder(run_id),
                    request_reader=p.ContactRequestReader(run_id),
                    bucket=TokenBucket(self.limits.requests_per_s, self.limits.request_burst),
                    malformed=TokenBucket(self.limits.malformed_per_s, self.limits.malformed_burst),
                )
                run.irregularity_watch = MatchingFlag(run.irregularity_pub)
                self._runs[run_id] = run
                self._by_request_key = {**self._by_request_key, keys.contact_request_key(run_id): run}
                return run
        with run.lock:
            run.use(model)
            run.last_step, run.last_active = None, time.monotonic()
            run.keys = None  # the configure's handshake sets the new ones (secure mode)
        return run

    def _wait_for_reply_subscriber(self, run: _Run) -> bool:
        # The client subscribes to replies before configuring; make sure this side has learnt
        # of it, so the reply to step 0 is not published to nobody (the slow-joiner problem).
        deadline = time.monotonic() + self._match_timeout_s
        while not has_matching(run.reply_pub):
            if time.monotonic() > deadline or self._closed:
                return False
            time.sleep(0.001)
        return True

    # ------------------------------------------------------------ contact (pub/sub)

    def _on_contact_request(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        if self._auth is not None and not self._authentic(key, data, _attachment(sample)):
            return
        self.serve_request(key, data)

    def _authentic(self, key: str, data: bytes, tag: bytes | None) -> bool:
        """Secure mode: whether a request carries its run's tag; one that does not is dropped
        unanswered (an error reply would end the run it forges) and logged."""
        run = self._by_request_key.get(key)
        if run is not None and run.keys is not None and run.keys.request_ok(data, tag):
            return True
        self._refused += 1
        if self._refused <= 10 or self._refused % 1000 == 0:  # an attacker cannot flood the log
            why = "its run is not configured" if run is None or run.keys is None else "bad or missing tag"
            log.warning(
                "dropped an unauthenticated contact request on %s (%s; %d so far)", key, why, self._refused
            )
        return False

    def _serve(self, key: str, data: bytes) -> None:
        """Answer one request. The common one — well formed, of a configured run — is read by
        the run's ContactRequestReader in a handful of operations; anything it refuses goes to
        the full decoder, which says what is wrong in the error reply."""
        run = self._by_request_key.get(key)  # a copy-on-write dict: read without the lock
        now = time.monotonic()
        if not (run.bucket if run is not None else self._unconfigured).take(now):
            self._rate_limited(key, data, run)  # O(1): no decoding, one error reply
            return
        request = None
        if run is not None:
            run.last_active = now
            request = run.request_reader.read(data)
        if request is None:
            if run is not None and not run.malformed.take(now):
                self._rate_limited(key, data, run, malformed=True)
                return
            try:
                run_id = keys.run_id_from_key(key)
            except ValueError:
                return  # not a concrete run key: there is nowhere to reply
            try:
                h = p.decode_contact_request(data, run_id).header
            except p.ProtocolError as exc:
                self._send_error(run_id, exc.code, str(exc), data)
                return
            if run is None:
                msg = (
                    f"run {run_id!r} is not configured: send a configure request to "
                    f"{keys.configure_key(run_id)} first"
                )
                self._send_error(run_id, p.ErrorCode.NOT_CONFIGURED, msg, data)
                return
            raise RuntimeError(f"request for step {h.step} decoded, but its reader refused it")
        assert run is not None  # a request the reader took is of a configured run
        step, time_ns, end_ns, seq, displacement, velocity = request
        with run.lock:  # one request of a run at a time, in order
            reason = run.order_error(step, time_ns)
            if reason is not None:
                self._send_error(run.run_id, p.ErrorCode.OUT_OF_ORDER, reason, data, run)
                return
            try:
                payload, irregularity_m = run.reply(step, time_ns, end_ns, seq, displacement, velocity)
            except Exception as exc:  # includes a non-finite result: never send it
                msg = f"model failed at step {step}: {type(exc).__name__}: {exc}"
                self._send_error(run.run_id, p.ErrorCode.MODEL_FAILED, msg, data, run)
                return
            run.answered(payload, step, time_ns, end_ns, irregularity_m)

    def _rate_limited(self, key: str, data: bytes, run: _Run | None, malformed: bool = False) -> None:
        if run is not None:
            run_id = run.run_id
        else:
            try:
                run_id = keys.run_id_from_key(key)
            except ValueError:
                return
        if malformed:
            msg = f"run {run_id!r}: more than {self.limits.malformed_per_s:g} malformed requests a second"
        elif run is None:
            rate = self.limits.unconfigured_per_s
            msg = f"more than {rate:g} requests a second for runs this service does not serve"
        else:
            msg = f"run {run_id!r}: more than {self.limits.requests_per_s:g} requests a second"
        self._send_error(run_id, p.ErrorCode.RATE_LIMITED, msg, data, run)

    def _send_error(
        self,
        run_id: str,
        code: p.ErrorCode,
        message: str,
        request: bytes,
        run: _Run | None = None,
    ) -> None:
        payload = p.encode_error(run_id, code, message, *_echo(request))
        if run is not None:
            run.put_reply(payload)
        elif not self._closed:
            self._session.put(keys.contact_reply_key(run_id), payload, congestion_control=CONGESTION)


def _attachment(message: zenoh.Sample | zenoh.Query) -> bytes | None:
    attachment = message.attachment
    return None if attachment is None else attachment.to_bytes()
