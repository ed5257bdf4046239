"""The recorder process: takes steps from the shared-memory ring and writes the MCAP file.

    python -m orchestrator.recorder_process CTRL_FD REPLY_FD RING_FD FILE_FD N_SLOTS

Started by `orchestrator.recorder_client.RecorderProcess` (docs/recording.md). Commands arrive on
CTRL_FD, replies leave on REPLY_FD (pickled tuples, multiprocessing.connection framing):

    ("init", RunConfig)      → ("ready", {"fast_append": bool})
    ("flush",)               → ("ok", None): every step handed over is in the file (OS buffers)
    ("summary",)             → ("summary", dict): IndexCalculator.summary() after every step
    ("close", summary|None)  → ("closed", RunReport), then the process ends

After a failure every command gets ("error", traceback); the failure is also flagged in the ring
header, so the stepping process sees it at its next step without a system call.

If the stepping process ends without close() (EOF on CTRL_FD, or a new parent pid), every step
it handed over is written and the file is finished with summary {"status": "aborted", ...} but
keeps its `.part` name: only close() names a recording complete. SIGINT is ignored: Ctrl-C
reaches the whole process group, and the run closes the recording through this process.
"""

from __future__ import annotations

import signal

if __name__ == "__main__":  # before the imports (~0.15 s): a Ctrl-C is not ours from the start
    signal.signal(signal.SIGINT, signal.SIG_IGN)

import contextlib
import os
import sys
import traceback
from multiprocessing.connection import Connection
from typing import Any

from orchestrator.mcap_run import MAX_BATCH, McapRun, peak_rss_mb, use_zstd_level
from orchestrator.native import use_fast_crc
from orchestrator.step_ring import RingReader

IDLE_S = 0.01  # between looks at the ring when there is not a batch yet
BATCH_STEPS = 64  # drain once this many are waiting (of the ring's 2048 slots: room to go on)
MAX_WAKEUPS = 5  # a smaller batch is taken after 50 ms (slow runs reach the file in time)
ZSTD_LEVEL = 1  # faster than mcap's default 3 and smaller on these chunks (mcap_run)
ABORTED = "the stepping process ended, or dropped its Recorder, without Recorder.close()"


class _Server:
    def __init__(self, ctrl: Connection, reply: Connection, ring: RingReader, run: McapRun,
                 parent_pid: int) -> None:
        self._ctrl, self._reply, self._ring, self._run = ctrl, reply, ring, run
        self._parent_pid = parent_pid
        self._next = 0  # next step to take from the ring
        self._error: str | None = None

    def serve(self) -> None:
        waited = 0  # wake-ups since the last drain
        while True:
            pending = self._ring.written - self._next
            # drain in batches: between batches the stepping process evicts our caches; steps
            # taken 64 at a time cost ~10 % less CPU than 5 at a time (recording_bench)
            if pending >= BATCH_STEPS or (pending and waited >= MAX_WAKEUPS):
                self._drain()
                waited = 0
                timeout = 0.0
            else:
                waited += 1
                timeout = IDLE_S
            if self._ctrl.poll(timeout):
                try:
                    command = self._ctrl.recv()
                except EOFError:
                    self._abort()
                    return
                if not self._handle(command):
                    return
            elif os.getppid() != self._parent_pid:  # parent gone, pipe still open (a fork?)
                self._abort()
                return

    def _drain(self) -> int:
        """Write every step published so far, up to MAX_BATCH at a time (a batch never wraps
        the ring); returns how many."""
        if self._error is not None:
            return 0
        ring, run = self._ring, self._run
        end = ring.written
        start = n = self._next
        try:
            while n < end:
                count = ring.contiguous(n, min(end - n, MAX_BATCH))
                run.write_batch(ring.batch(n, count))  # views into the slots
                n += count
                ring.release(n - 1)  # only now may the stepping side reuse the slots
        except BaseException:
            self._fail(traceback.format_exc())
        self._next = n
        return n - start

    def _handle(self, command: tuple[Any, ...]) -> bool:
        """Answer one command (exactly one reply); False when the process should end."""
        kind = command[0]
        failed_before = self._error is not None
        self._drain()  # every step published before the command was sent
        if self._error is None:
            try:
                return self._answer(kind, command)
            except BaseException:
                self._fail(traceback.format_exc())  # the error is the reply
        elif failed_before:
            self._send(("error", self._error))
        return kind != "close"

    def _answer(self, kind: str, command: tuple[Any, ...]) -> bool:
        if kind == "flush":
            self._run.flush()
            self._send(("ok", None))
        elif kind == "summary":
            self._send(("summary", self._run.indices.summary()))
        elif kind == "close":
            report = self._run.finish(command[1])
            report.peak_rss_mb = peak_rss_mb()
            self._send(("closed", report))
            return False
        else:
            raise ValueError(f"unknown recorder command {kind!r}")
        return True

    def _abort(self) -> None:
        """The stepping process is gone: write what it handed over, finish the `.part` file."""
        if self._error is not None:
            return
        self._drain()
        if self._error is None:
            try:
                self._run.finish({"status": "aborted", "error": ABORTED})
            except BaseException:
                self._run.abandon()

    def _fail(self, text: str) -> None:
        self._error = text
        self._run.abandon()
        self._send(("error", text))
        self._ring.set_failed()  # after the message: whoever sees the flag finds the message

    def _send(self, message: tuple[str, Any]) -> None:
        with contextlib.suppress(OSError):  # the stepping process is gone: nobody to tell
            self._reply.send(message)


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a file-size limit becomes an OSError the caller sees instead of a silent death
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    ctrl_fd, reply_fd, ring_fd, file_fd, n_slots = (int(a) for a in (argv or sys.argv[1:]))
    ctrl = Connection(ctrl_fd, writable=False)
    reply = Connection(reply_fd, readable=False)
    parent_pid = os.getppid()
    use_zstd_level(ZSTD_LEVEL)
    use_fast_crc()  # the chunk CRCs by PCLMULQDQ where the CPU has it (zlib's values)
    try:
        _, config = ctrl.recv()
        ring = RingReader(ring_fd, n_slots)
        run = McapRun(os.fdopen(file_fd, "wb"), config)
    except BaseException:
        with contextlib.suppress(OSError):
            reply.send(("error", traceback.format_exc()))
        return 1
    with contextlib.suppress(OSError):
        reply.send(("ready", {"fast_append": run.fast_append}))
    _Server(ctrl, reply, ring, run, parent_pid).serve()
    ring.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
