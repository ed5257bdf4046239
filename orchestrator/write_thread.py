"""Where a step's messages go after serialisation: straight into the writer, or via a worker thread.

Both sinks apply the same flush policy: after a step whose log time reaches the next flush time,
`Writer.flush()` closes the open chunk and hands the file everything so far, so a killed run loses
at most `flush_every_ns` of simulated time (plus, for the thread, the batch not yet handed over).

Why a thread: chunk compression (zstd) is ~40 % of the recording cost and releases the GIL, so on
a second core it runs alongside the simulation loop instead of inside `record_step`.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Sequence

from mcap.writer import Writer

from orchestrator.mcap_batch import StepAppender
from orchestrator.mcap_format import Records

Messages = Sequence[tuple[int, bytes]]
Batch = list[tuple[int, int, Messages]]


class SyncSink:
    """Appends and flushes in the caller's thread."""

    def __init__(self, writer: Writer, appender: StepAppender, flush_every_ns: int) -> None:
        self._writer = writer
        self._appender = appender
        self._flush_every_ns = flush_every_ns
        self._next_flush_ns = 0

    def flush_due(self, log_time: int) -> bool:
        """Whether the step at `log_time` ends a flush interval (the next one starts there)."""
        if log_time < self._next_flush_ns:
            return False
        self._next_flush_ns = log_time + self._flush_every_ns
        return True

    def append(self, log_time: int, sequence: int, messages: Messages) -> None:
        self._appender.append(log_time, sequence, messages)
        if self.flush_due(log_time):
            self._writer.flush()

    def append_records(self, records: Records) -> None:
        """Many steps, flushed after the same steps as `append` one by one would."""
        self._appender.append_records(records, self.flush_due)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        """Everything appended is in the writer (nothing to wait for)."""


class ThreadSink:
    """Hands batches of steps to a worker thread that appends and flushes.

    The queue is bounded (`max_batches` of `batch_steps` steps): if the worker falls behind,
    `append` waits (back-pressure) rather than letting memory and the crash-loss window grow.
    An exception in the worker is re-raised in the caller at the next `append`, `flush` or
    `close`.
    """

    def __init__(self, writer: Writer, appender: StepAppender, flush_every_ns: int, *,
                 batch_steps: int = 32, max_batches: int = 8) -> None:
        self._sync = SyncSink(writer, appender, flush_every_ns)
        self._batch_steps = batch_steps
        self._batch: Batch = []
        self._queue: queue.Queue[Batch | Records | threading.Event | None] = queue.Queue(
            maxsize=max_batches)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="railcosim-mcap-writer", daemon=True)
        self._thread.start()

    def append(self, log_time: int, sequence: int, messages: Messages) -> None:
        self._batch.append((log_time, sequence, messages))
        if len(self._batch) >= self._batch_steps:
            self._put(self._batch)
            self._batch = []

    def append_records(self, records: Records) -> None:
        """Many steps at once (one item of the queue)."""
        if self._batch:
            self._put(self._batch)
            self._batch = []
        self._put(records.detached())  # the formatter's buffer is reused by its next batch

    def flush(self) -> None:
        """Wait until everything appended so far is flushed to the file."""
        if self._batch:
            self._put(self._batch)
            self._batch = []
        done = threading.Event()
        self._put(done)
        while not done.wait(0.5):
            self._check()
        self._check()

    def close(self) -> None:
        """Hand over the last batch and wait for the worker to finish it."""
        if self._thread.is_alive():
            if self._batch:
                self._put(self._batch)
                self._batch = []
            self._put(None)
            self._thread.join()
        self._check()

    def _put(self, item: Batch | Records | threading.Event | None) -> None:
        while True:
            self._check()
            try:
                self._queue.put(item, timeout=0.5)
                return
            except queue.Full:
                continue

    def _check(self) -> None:
        if self._error is not None:
            raise RuntimeError("the MCAP writer thread failed") from self._error

    def _run(self) -> None:
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    return
                if isinstance(item, threading.Event):
                    self._sync.flush()
                    item.set()
                    continue
                if isinstance(item, Records):
                    self._sync.append_records(item)
                    continue
                for log_time, sequence, messages in item:
                    self._sync.append(log_time, sequence, messages)
        except BaseException as exc:  # reported to the caller; the thread ends
            self._error = exc
            self._drain()

    def _drain(self) -> None:
        # unblock a caller waiting on a full queue or a flush event
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, threading.Event):
                item.set()
