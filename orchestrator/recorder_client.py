"""The stepping process's handle on its recorder process (orchestrator.recorder_process).

`write` copies a step into the shared-memory ring and returns (a few µs); the recorder process
does the indices, the formatting, the compression and the file. Commands (flush, index summary,
close) go through a pipe and wait for the answer. A failure of the recorder process (an
exception, or its death) is raised by the next `write` (at once for an exception, flagged in the
ring header; for a death as soon as the ring is full) and by every later call.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
import weakref
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from orchestrator.mcap_run import MESSAGES_PER_STEP, RunConfig, RunReport
from orchestrator.step_ring import RingWriter

try:
    import fcntl
except ImportError:  # not POSIX: the thread does the recording there (recording.Recorder)
    fcntl = None  # type: ignore[assignment]
from track_service.result import ContactResult, ContactValues

# 8 MiB: ~0.2–0.4 s of steps at 100–200 µs a step, so the run need not wait while the
# recorder process starts (0.15–0.3 s), nor when it falls behind for a moment
DEFAULT_SLOTS = 2048
START_TIMEOUT_S = 60.0
PIPE_BYTES = 1 << 20  # Linux's default limit for an unprivileged pipe
READY_POLL_STEPS = 32  # while the recorder process starts, look for its answer every 32 steps
EXIT_TIMEOUT_S = 30.0


class RecorderError(RuntimeError):
    """The recorder process failed; `__cause__` carries its traceback when it sent one."""


class RecorderProcessError(Exception):
    def __str__(self) -> str:
        return f"\n\nthe recorder process's traceback:\n{self.args[0]}"


def _child_env() -> dict[str, str]:
    # the child imports the same orchestrator package as this process
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env


def start_method() -> str:
    """How the recorder process starts: "fork" (Linux, from the main thread;
    RAILCOSIM_RECORDER_START=spawn to change it) or "spawn" (a fresh interpreter that imports
    numpy, mcap and the recorder: ~0.25 s of CPU, which on 2 cores competes with the run;
    docs/recording.md). A run on another thread (a Dask worker's task thread) spawns: the
    threads of such a host (its event loop, its monitors) are not ours to vouch for."""
    wanted = os.environ.get("RAILCOSIM_RECORDER_START", "fork")
    if wanted not in ("fork", "spawn"):
        raise ValueError(f"RAILCOSIM_RECORDER_START must be fork or spawn, got {wanted!r}")
    forkable = sys.platform == "linux" and threading.current_thread() is threading.main_thread()
    return "fork" if wanted == "fork" and forkable else "spawn"


class ForkedProcess:
    """The parent's handle on a forked recorder process: what is used of `subprocess.Popen`."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            pid, status = os.waitpid(self.pid, 0 if deadline is None else os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
            elif deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"recorder process {self.pid}", timeout or 0.0)
            else:
                time.sleep(0.001)
        return self.returncode

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)


def fork_recorder(fds: tuple[int, ...], n_slots: int) -> ForkedProcess:
    """The recorder process as a fork of this one: it has numpy, mcap and the recorder's code
    loaded already (the run imported them), so it starts at once. The child runs nothing of the
    parent's but the recorder: the parent's objects are frozen out of its garbage collection
    (a Zenoh session of the parent's must never be finalised there), every descriptor but its
    four is closed (the parent's sockets, the other ends of its own pipes), and it leaves by
    `os._exit`, never back into the parent's code."""
    for stream in (sys.stdout, sys.stderr):  # nothing buffered here is written twice
        with contextlib.suppress(Exception):
            stream.flush()
    with warnings.catch_warnings():  # 3.12+: "multi-threaded, fork() may deadlock": the child
        warnings.simplefilter("ignore", DeprecationWarning)  # takes no lock of those threads
        pid = os.fork()
    if pid:
        return ForkedProcess(pid)
    code = 1
    try:
        gc.freeze()
        for sig in signal.valid_signals():  # the parent's Python handlers are not the recorder's
            with contextlib.suppress(OSError, ValueError, TypeError):
                if callable(signal.getsignal(sig)):
                    signal.signal(sig, signal.SIG_DFL)
        os.setsid()  # a session of its own, as when spawned: a terminal's Ctrl-C is not for it
        devnull = os.open(os.devnull, os.O_RDWR)
        os.dup2(devnull, 0)
        os.dup2(devnull, 1)
        low = 3
        for fd in sorted(fds):
            os.closerange(low, fd)
            low = fd + 1
        os.closerange(low, 1 << 20)
        from orchestrator import recorder_process

        code = recorder_process.main([*map(str, fds), str(n_slots)])
    finally:
        os._exit(code)


def _hang_up(ctrl: Connection, reply: Connection) -> None:
    # an unclosed Recorder: EOF tells the process to finish what it has as a .part file
    ctrl.close()
    reply.close()


class RecorderProcess:
    """Starts the recorder process on `file` (an open `.part` file, handed over and closed here);
    it waits for `configure` before it writes anything, so a run can start it before its own
    set-up (recording.StartedRecorder)."""

    def __init__(self, file: BinaryIO, n_slots: int = DEFAULT_SLOTS) -> None:
        self._ring = RingWriter(n_slots)
        ctrl_r, ctrl_w = os.pipe()
        # the config (its IndexCalculator's windows: ~100 kB at 5 ms steps) fits the pipe, so
        # sending it does not wait for the child to read it after its imports
        with contextlib.suppress(AttributeError, OSError):  # Linux only; else the send waits
            fcntl.fcntl(ctrl_w, fcntl.F_SETPIPE_SZ, PIPE_BYTES)  # type: ignore[union-attr]
        reply_r, reply_w = os.pipe()
        fds = (ctrl_r, reply_w, self._ring.fd, file.fileno())
        try:
            # a session of its own: a Ctrl-C on the terminal does not reach it (it ignores
            # SIGINT too); it ends when the run closes the recording or goes away
            # -P (3.11+): not the current directory first on sys.path, so the child imports the
            # orchestrator this process runs (_child_env), not one that happens to be there
            self._proc: subprocess.Popen[bytes] | ForkedProcess = (
                fork_recorder(fds, n_slots) if start_method() == "fork" else subprocess.Popen(
                    [sys.executable, *(["-P"] if sys.version_info >= (3, 11) else []), "-m",
                     "orchestrator.recorder_process", *map(str, fds), str(n_slots)],
                    pass_fds=fds, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    env=_child_env(), start_new_session=True))
        except BaseException:
            for fd in (ctrl_w, reply_r):
                os.close(fd)
            self._ring.close()
            raise
        finally:
            for fd in (ctrl_r, reply_w):
                os.close(fd)
            self._ring.close_fd()
            file.close()  # the child has its own descriptor; nothing was written here
        self._ctrl = Connection(ctrl_w, readable=False)
        self._reply = Connection(reply_r, writable=False)
        self._finalizer = weakref.finalize(self, _hang_up, self._ctrl, self._reply)
        self._error: tuple[str, str | None] | None = None  # message, remote traceback
        self._report: RunReport | None = None
        self._handed: int | None = None  # the ring's count, kept when the ring is unmapped
        # not waited for here: the process starts (~0.2 s, imports) while the run sets out, and
        # the ring holds the first steps meanwhile; `write` looks for its answer every
        # READY_POLL_STEPS steps until it is there (a poll is a system call), every other call
        # waits for it
        self._ready: dict[str, Any] | None = None
        self._start_deadline = time.monotonic() + START_TIMEOUT_S
        self._configured = False

    def configure(self, config: RunConfig) -> None:
        """Send the run's configuration, once (the process writes nothing before it)."""
        if self._configured:
            raise RuntimeError("the recorder process is configured already")
        self._configured = True
        try:
            self._send(("init", config))
        except BaseException:
            self._shutdown()
            raise

    @property
    def fast_append(self) -> bool:
        return bool(self._await_ready()["fast_append"])

    def _await_ready(self, wait: bool = True) -> dict[str, Any]:
        """The process's "ready" answer (waiting for it, at most until the start deadline, if
        `wait`); raises RecorderError if it failed to start. Without `wait`, {} while it starts."""
        if self._ready is None:
            if self._error is None:
                left = self._start_deadline - time.monotonic()
                if not self._reply.poll(max(0.0, left) if wait else 0.0):
                    if not wait and left > 0.0:
                        return {}
                    self._fail(f"the recorder process did not start within {START_TIMEOUT_S:g} s")
                else:
                    self._ready = self._receive("ready")
            if self._ready is None:
                self._raise()
        assert self._ready is not None
        return self._ready

    @property
    def pid(self) -> int:
        """The recorder process's pid, once it is up (has answered the start)."""
        self._await_ready()
        return self._proc.pid

    # -- per step --------------------------------------------------------------------------

    def write(self, step: int, time_ns: int, outputs: np.ndarray,
              contact: ContactResult | ContactValues, cosim: Mapping[str, Any],
              track_position_m: float) -> None:
        if self._error is not None or self._ring.failed:
            self._raise()
        if self._ready is None and not self._ring.written % READY_POLL_STEPS:
            self._await_ready(wait=False)  # raises if it failed to start
        self._ring.put(step, time_ns, track_position_m, outputs, contact, cosim,
                       self._check_alive)

    def _check_alive(self) -> None:
        # while the ring is full: anything on the reply pipe now is "ready", an error or EOF
        if self._ready is None:
            self._await_ready(wait=False)
        elif self._ring.failed or self._reply.poll():
            self._raise()

    # -- counts ----------------------------------------------------------------------------

    @property
    def steps_handed_over(self) -> int:
        return self._ring.written if self._handed is None else self._handed

    @property
    def message_count(self) -> int:
        if self._report is not None:
            return self._report.messages
        return self.steps_handed_over * MESSAGES_PER_STEP

    @property
    def full_waits(self) -> int:
        return self._ring.full_waits

    @property
    def full_wait_s(self) -> float:
        return self._ring.full_wait_s

    # -- commands --------------------------------------------------------------------------

    def flush(self) -> None:
        self._request(("flush",), "ok")

    def indices_summary(self) -> dict[str, Any]:
        return self._request(("summary",), "summary")

    def finish(self, summary: Mapping[str, Any] | None) -> RunReport:
        """Every step written, the file finished (not renamed), the process ended."""
        try:
            report = self._request(("close", None if summary is None else dict(summary)), "closed")
        finally:
            self._shutdown()
        self._report = report
        return report

    def abandon(self) -> None:
        self._shutdown()

    # -- plumbing --------------------------------------------------------------------------

    def _request(self, command: tuple[Any, ...], expect: str) -> Any:
        if self._error is not None:
            self._raise()
        self._await_ready()
        self._send(command)
        return self._receive(expect)

    def _send(self, message: tuple[Any, ...]) -> None:
        try:
            self._ctrl.send(message)
        except OSError:
            self._died()
            self._raise()

    def _receive(self, expect: str) -> Any:
        if self._error is None:
            try:
                kind, value = self._reply.recv()
            except (EOFError, OSError):
                self._died()
            else:
                if kind == expect:
                    return value
                if kind == "error":
                    self._fail(str(value).strip().splitlines()[-1], str(value))
                else:
                    self._fail(f"unexpected reply {kind!r} from the recorder process")
        self._raise()

    def _died(self) -> None:
        try:
            code = self._proc.wait(EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            code = None
        self._fail(f"the recorder process ended unexpectedly (exit code {code})")

    def _fail(self, message: str, remote_traceback: str | None = None) -> None:
        if self._error is None:
            self._error = (message, remote_traceback)

    def _raise(self) -> Any:
        if self._error is None:  # flagged in the ring, or seen on the pipe: read what it is
            self._receive("error report")  # never the expected reply: records the failure
        assert self._error is not None
        message, remote = self._error
        raise RecorderError(f"recording failed: {message}") from (
            RecorderProcessError(remote) if remote else None)

    def _shutdown(self) -> None:
        """Hang up and wait for the process; kill it if it does not end."""
        self._finalizer()
        try:
            self._proc.wait(EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._handed is None:
            self._handed = self._ring.written
            self._ring.close()
