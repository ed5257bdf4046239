"""A shared-memory ring of communication steps from the stepping process to the recorder process.

Why: formatting and compressing a step costs the stepping process ~350 µs (GIL contention
included); copying its raw numbers into shared memory costs a few µs. One writer (the stepping
process) and one reader (the recorder process), no locks: the writer fills a slot, then publishes
it by advancing `written`; the reader takes it, then frees it by advancing `read`. A full ring
makes the writer wait (counted), so nothing is ever dropped.

The counters are aligned int64 words in cache lines of their own. On x86-64 stores become visible
to the other core in program order (TSO), which is all the publish protocol needs; a weakly
ordered CPU would need a fence between a slot's data and the counter.

Memory: an anonymous memfd (a deleted temporary file where there is none), shared by passing its
descriptor to the child, so nothing is left in /dev/shm when either process is killed.

Slot layout (little-endian; SLOT_BYTES each):
    step int64, time_ns int64, track_position_m float64, cosim_mode int64 |
    the step's raw numbers (step_batch: 75 FMU outputs, the ContactResult buffer; 355 float64) |
    /cosim/step: n values (float64 or int64) and n kind bytes when cosim_mode is -1, else JSON
    text of cosim_mode bytes (step_batch.CosimEncoder)

The reader sees the slots as numpy arrays with a stride of one slot (`RingReader.batch`): a batch
of steps is handed to the engine without a copy.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
import tempfile
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from orchestrator.step_batch import RAW_FLOATS, CosimEncoder, StepBatch, copy_step
from track_service.result import ContactResult, ContactValues

SLOT_BYTES = 4096
HEADER_BYTES = 256
_WRITTEN, _READ, _FAILED = 0, 8, 16  # int64 word indices: one 64-byte line each

_HEAD = struct.Struct("<qqdq")  # step, time_ns, track_position_m, cosim_mode
RAW_OFFSET = _HEAD.size
COSIM_OFFSET = RAW_OFFSET + RAW_FLOATS * 8
COSIM_CAPACITY = SLOT_BYTES - COSIM_OFFSET  # bytes of /cosim/step numbers or JSON per slot


def ring_bytes(n_slots: int) -> int:
    return HEADER_BYTES + n_slots * SLOT_BYTES


def _anonymous_fd(size: int) -> int:
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("railcosim-step-ring", os.MFD_CLOEXEC)
    else:  # no memfd (macOS): an unlinked temporary file does the same, via the page cache
        with tempfile.TemporaryFile() as f:
            fd = os.dup(f.fileno())
    os.ftruncate(fd, size)
    return fd


class _Ring:
    def __init__(self, fd: int, n_slots: int) -> None:
        self.n_slots = n_slots
        # MAP_POPULATE: the pages are there from the start, the steps need not fault them in
        flags = mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)
        self._mm = mmap.mmap(fd, ring_bytes(n_slots), flags=flags)
        self._buf = memoryview(self._mm)
        self._hdr = self._buf[:HEADER_BYTES].cast("q")

    def _slots(self, dtype: Any, offset: int, count: int = 0) -> np.ndarray:
        """Field at `offset` of every slot: (n_slots,) or (n_slots, count), one slot apart."""
        dtype = np.dtype(dtype)
        shape = (self.n_slots, count) if count else (self.n_slots,)
        strides = (SLOT_BYTES, dtype.itemsize) if count else (SLOT_BYTES,)
        return np.ndarray(shape, dtype, self._buf, HEADER_BYTES + offset, strides)

    @property
    def written(self) -> int:
        """Steps published so far (the writer's count of steps handed over)."""
        return self._hdr[_WRITTEN]

    @property
    def read(self) -> int:
        """Steps the reader has finished with."""
        return self._hdr[_READ]

    @property
    def failed(self) -> bool:
        return self._hdr[_FAILED] != 0

    def close(self) -> None:
        with contextlib.suppress(BufferError):  # a view still held elsewhere: the GC unmaps
            self._hdr.release()
            self._buf.release()
            self._mm.close()


class RingWriter(_Ring):
    """The stepping side. `fd` is for the child (pass_fds); close it with `close_fd` after."""

    def __init__(self, n_slots: int) -> None:
        if n_slots < 1:
            raise ValueError(f"the ring needs at least one slot, got {n_slots}")
        self.fd = _anonymous_fd(ring_bytes(n_slots))
        super().__init__(self.fd, n_slots)
        self.full_waits = 0  # times put() found the ring full and waited
        self.full_wait_s = 0.0  # total time it waited
        self._raw = list(self._slots(np.float64, RAW_OFFSET, RAW_FLOATS))  # one view per slot
        self._cosim = CosimEncoder()

    def close_fd(self) -> None:
        os.close(self.fd)

    def close(self) -> None:
        self._raw.clear()  # drop the numpy views first, so the mapping can close
        super().close()

    def put(self, step: int, time_ns: int, track_position_m: float, outputs: np.ndarray,
            contact: ContactResult | ContactValues, cosim: Mapping[str, Any],
            check: Callable[[], None]) -> None:
        """Copy one step into the next slot and publish it; wait while the ring is full.

        `outputs` must be float64 of shape (75,). `check` is called while waiting and raises if
        the reader is gone. Nothing is published if the step does not fit (an error is raised).
        """
        hdr = self._hdr
        n = hdr[_WRITTEN]
        if n - hdr[_READ] >= self.n_slots:
            self._wait_for_space(n, check)
        i = n % self.n_slots
        start = HEADER_BYTES + i * SLOT_BYTES
        copy_step(outputs, contact, self._raw[i])
        mode = self._cosim.encode_into(self._buf, start + COSIM_OFFSET, COSIM_CAPACITY, step,
                                       time_ns, cosim)
        _HEAD.pack_into(self._buf, start, step, time_ns, track_position_m, mode)
        hdr[_WRITTEN] = n + 1  # publish: after the data

    def _wait_for_space(self, n: int, check: Callable[[], None]) -> None:
        self.full_waits += 1
        t0 = time.perf_counter()
        try:
            while n - self._hdr[_READ] >= self.n_slots:
                check()
                time.sleep(100e-6)
        finally:
            self.full_wait_s += time.perf_counter() - t0


class RingReader(_Ring):
    """The recorder side: `batch(n, count)` gives steps n … n+count-1 as views, `release(n)` frees
    every step up to n."""

    def __init__(self, fd: int, n_slots: int) -> None:
        super().__init__(fd, n_slots)
        os.close(fd)  # the mapping keeps the memory
        # every field of every slot as one strided array, made once: a batch builds no copies
        self._step = self._slots(np.int64, 0)
        self._time = self._slots(np.int64, 8)
        self._position = self._slots(np.float64, 16)
        self._mode = self._slots(np.int64, 24)
        self._raw = self._slots(np.float64, RAW_OFFSET, RAW_FLOATS)
        self._cosim = self._slots(np.uint8, COSIM_OFFSET, COSIM_CAPACITY)

    def contiguous(self, n: int, count: int) -> int:
        """How many of the `count` steps from n lie in consecutive slots (a batch never wraps)."""
        return min(count, self.n_slots - n % self.n_slots)

    def batch(self, n: int, count: int) -> StepBatch:
        """Steps n … n+count-1 (consecutive slots: see `contiguous`), views valid until released."""
        i = n % self.n_slots
        if i + count > self.n_slots:
            raise ValueError("a batch of the ring must not wrap")
        rows = slice(i, i + count)
        return StepBatch(self._step[rows], self._time[rows], self._position[rows],
                         self._raw[rows], self._mode[rows], self._cosim[rows])

    def release(self, n: int) -> None:
        self._hdr[_READ] = n + 1

    def set_failed(self) -> None:
        self._hdr[_FAILED] = 1

    def close(self) -> None:
        for name in ("_step", "_time", "_position", "_mode", "_raw", "_cosim"):
            delattr(self, name)  # drop the numpy views first, so the mapping can close
        super().close()
