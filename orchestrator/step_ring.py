"""A shared-memory ring of communication steps from the stepping process to the recorder process.

Why: formatting and compressing a step costs the stepping process ~350 µs (GIL contention
included); copying its raw numbers into shared memory costs ~10 µs. One writer (the stepping
process) and one reader (the recorder process), no locks: the writer fills a slot, then publishes
it by advancing `written`; the reader takes it, then frees it by advancing `read`. A full ring
makes the writer wait (counted), so nothing is ever dropped.

The counters are aligned int64 words in cache lines of their own. On x86-64 stores become visible
to the other core in program order (TSO), which is all the publish protocol needs; a weakly
ordered CPU would need a fence between a slot's data and the counter.

Memory: an anonymous memfd (a deleted temporary file where there is none), shared by passing its
descriptor to the child, so nothing is left in /dev/shm when either process is killed.

Slot layout (little-endian; SLOT_BYTES each):
    step int64, time_ns int64, cosim_len int64, track_position_m float64 | 75 FMU outputs float64 |
    the ContactResult arrays in ARRAY_FIELDS order (float64; in_contact as 8 bools) | cosim JSON
"""

from __future__ import annotations

import contextlib
import math
import mmap
import os
import struct
import tempfile
import time
from collections.abc import Callable
from operator import attrgetter

import numpy as np

from orchestrator.mcap_run import WHEEL_ARRAYS
from track_service.result import ARRAY_FIELDS, BOOL_FIELDS, ContactResult

N_OUTPUTS = 75
SLOT_BYTES = 4096
HEADER_BYTES = 256
_WRITTEN, _READ, _FAILED = 0, 8, 16  # int64 word indices: one 64-byte line each

_HEAD = struct.Struct("<qqqd")  # step, time_ns, cosim_len, track_position_m
_F64, _BOOL = np.dtype(np.float64), np.dtype(np.bool_)
_FIELDS = tuple(ARRAY_FIELDS.items())
_DTYPES = tuple(_BOOL if name in BOOL_FIELDS else _F64 for name, _ in _FIELDS)
_contact_arrays = attrgetter(*ARRAY_FIELDS)
OUTPUTS_OFFSET = _HEAD.size
CONTACT_OFFSET = OUTPUTS_OFFSET + N_OUTPUTS * 8
COSIM_OFFSET = CONTACT_OFFSET + sum(math.prod(shape) * d.itemsize
                                    for (_, shape), d in zip(_FIELDS, _DTYPES, strict=True))
# the outputs and the per-wheel fields are adjacent in a slot: one piece of the engine's vector
if tuple(ARRAY_FIELDS)[:len(WHEEL_ARRAYS)] != WHEEL_ARRAYS:
    raise ImportError("step_ring: ARRAY_FIELDS no longer starts with mcap_run.WHEEL_ARRAYS")
_LEAD = N_OUTPUTS + sum(math.prod(ARRAY_FIELDS[name]) for name in WHEEL_ARRAYS)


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
        self._mm = mmap.mmap(fd, ring_bytes(n_slots))
        self._buf = memoryview(self._mm)
        self._hdr = self._buf[:HEADER_BYTES].cast("q")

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

    def close_fd(self) -> None:
        os.close(self.fd)

    def put(self, step: int, time_ns: int, track_position_m: float, outputs: np.ndarray,
            contact: ContactResult, cosim_json: bytes, check: Callable[[], None]) -> None:
        """Copy one step into the next slot and publish it; wait while the ring is full.

        `outputs` must be float64 of shape (75,). `check` is called while waiting and raises if
        the reader is gone.
        """
        arrays = _contact_arrays(contact)
        try:
            if tuple(a.dtype for a in arrays) != _DTYPES:
                raise TypeError
        except (AttributeError, TypeError):  # lists, float32, 0/1 floats: convert (slow path)
            arrays = tuple(np.asarray(a, dtype=d) for a, d in zip(arrays, _DTYPES, strict=True))
        # one join, one copy into shared memory (cheaper than per-array assignments)
        data = b"".join((_HEAD.pack(step, time_ns, len(cosim_json), track_position_m),
                         outputs.tobytes(), *[a.tobytes() for a in arrays], cosim_json))
        if len(data) - len(cosim_json) != COSIM_OFFSET:
            raise ValueError("a ContactResult array has the wrong size")
        if len(data) > SLOT_BYTES:
            raise ValueError(f"/cosim/step message of {len(cosim_json)} bytes: at most "
                             f"{SLOT_BYTES - COSIM_OFFSET} fit a ring slot")
        hdr = self._hdr
        n = hdr[_WRITTEN]
        if n - hdr[_READ] >= self.n_slots:
            self._wait_for_space(n, check)
        start = HEADER_BYTES + (n % self.n_slots) * SLOT_BYTES
        self._buf[start:start + len(data)] = data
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


class Step:
    """One slot as the reader sees it: views into shared memory, valid until `release`."""

    __slots__ = ("contact", "outputs", "start", "vector_parts")

    def __init__(self, buf: memoryview, start: int) -> None:
        self.start = start
        self.outputs = np.frombuffer(buf, _F64, N_OUTPUTS, start + OUTPUTS_OFFSET)
        arrays = {}
        offset = start + CONTACT_OFFSET
        for (name, shape), dtype in zip(_FIELDS, _DTYPES, strict=True):
            count = math.prod(shape)
            arrays[name] = np.frombuffer(buf, dtype, count, offset).reshape(shape)
            offset += count * dtype.itemsize
        self.contact = ContactResult(step=0, time_s=0.0, end_time_s=0.0, **arrays)
        # mcap_run's step vector in 3 pieces: outputs + per-wheel fields, generalized, irregularity
        self.vector_parts = (np.frombuffer(buf, _F64, _LEAD, start + OUTPUTS_OFFSET),
                             arrays["generalized_force"].reshape(-1),
                             arrays["irregularity_m"].reshape(-1))


class RingReader(_Ring):
    """The recorder side: `take(n)` gives step n's slot, `release(n)` frees it."""

    def __init__(self, fd: int, n_slots: int) -> None:
        super().__init__(fd, n_slots)
        os.close(fd)  # the mapping keeps the memory
        # one set of views per slot, made once: taking a step builds no arrays
        self._steps = [Step(self._buf, HEADER_BYTES + i * SLOT_BYTES) for i in range(n_slots)]

    def take(self, n: int) -> tuple[int, int, float, Step, bytes]:
        """step, time_ns, track_position_m, the slot's views, and a copy of the cosim JSON."""
        slot = self._steps[n % self.n_slots]
        step, time_ns, cosim_len, position = _HEAD.unpack_from(self._buf, slot.start)
        begin = slot.start + COSIM_OFFSET
        return step, time_ns, position, slot, bytes(self._buf[begin:begin + cosim_len])

    def release(self, n: int) -> None:
        self._hdr[_READ] = n + 1

    def set_failed(self) -> None:
        self._hdr[_FAILED] = 1

    def close(self) -> None:
        self._steps.clear()  # drop the numpy views first, so the mapping can close
        super().close()
