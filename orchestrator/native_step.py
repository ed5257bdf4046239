"""The master's per-step work in compiled code (master_kernels.c), where the kernels are built.

`NativeStep` does what `CoSimulation.step` does between the contact's arrival and the FMU's
outputs, for the newmark and explicit schemes: the inputs in `pack_inputs`' layout, set, doStep,
get, and the force the FMU's linearisation gives at the step end (`CoSimulation._predicted`).
`NativeReplyReader` reads the contact reply awaited as `ContactReplyReader.read_values` does.
Both give the Python code's results bit for bit (tests/test_master_kernels.py); where the kernels
are not available (`orchestrator.native.status()`), or with RAILCOSIM_NATIVE=0, the Python code
runs. Measured in docs/protocol.md ("Where a step's time goes").
"""

from __future__ import annotations

import ctypes
import sys

import numpy as np

from orchestrator import native
from track_service import protocol as p
from track_service.result import ARRAY_FIELDS, BUFFER_SIZE, FIELD_SLICES, ContactValues
from vehicle_fmu import variables as v
from vehicle_fmu.runtime import (
    READING_OUTPUTS,
    SETTING_INPUTS,
    VehicleFMU,
    VehicleFMUError,
    do_step_call,
)

_I64, _PTR, _F64 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
_STEP_FAILED = {1: SETTING_INPUTS, 3: READING_OUTPUTS}  # 2: doStep, with its time
_FLAGS = FIELD_SLICES["in_contact"]


class _Master(ctypes.Structure):
    """master_kernels.c's railcosim_master, field for field."""

    _fields_ = [("instance", _PTR), ("set_fn", _PTR), ("get_fn", _PTR), ("step_fn", _PTR),
                ("in_vrs", _PTR), ("out_vrs", _PTR), ("inputs", _PTR), ("outputs", _PTR),
                *((name, _I64) for name in (
                    "fmi_version", "n_inputs", "n_outputs", "per_wheelset", "in_force", "in_dfdu",
                    "in_dfdv", "in_rail", "in_rail_rate", "ws_disp", "ws_rate", "c_force", "c_ku",
                    "c_cv", "c_rail", "c_rail_rate", "jacobians")),
                ("step_s", _F64)]


def available() -> bool:
    """The kernels are built, and this machine is little-endian: railcosim_read_reply copies the
    reply's little-endian float64 values as native doubles."""
    return sys.byteorder == "little" and native.function("railcosim_master_step") is not None


class NativeStep:
    """One FMU communication step from the contact values at its start (see the module)."""

    def __init__(self, fmu: VehicleFMU, jacobians: bool, step_s: float) -> None:
        fn = native.function("railcosim_master_step")
        if fn is None:
            raise RuntimeError(f"the master kernels are not available: {native.status()}")
        if (v.N_WHEELSETS != 4 or ARRAY_FIELDS["generalized_force"] != (4, 4)
                or FIELD_SLICES["rail_rate"].start != FIELD_SLICES["rail_offset"].stop):
            raise RuntimeError("master_kernels.c assumes 4 wheelsets of 4 DOFs and the rail rate "
                               "right after the rail offset in the contact buffer")
        raw = fmu.raw_calls()
        self._fmu, self._fn = fmu, fn  # the FMU owns what the pointers point to
        self._master = _Master(
            raw.instance, raw.set_fn, raw.get_fn, raw.step_fn, raw.in_vrs, raw.out_vrs,
            native.pointer(raw.inputs), native.pointer(raw.outputs), raw.fmi_version, v.N_INPUTS,
            v.N_OUTPUTS, v.INPUTS_PER_WHEELSET, v.IN_FORCE, v.IN_DFDU, v.IN_DFDV, v.IN_RAIL,
            v.IN_RAIL_RATE, v.WHEELSET_DOF_INDEX[0], v.N_DOF + v.WHEELSET_DOF_INDEX[0],
            FIELD_SLICES["generalized_force"].start, FIELD_SLICES["stiffness_jacobian"].start,
            FIELD_SLICES["damping_jacobian"].start, FIELD_SLICES["rail_offset"].start,
            FIELD_SLICES["rail_rate"].start, int(jacobians), step_s)
        self._master_ptr = ctypes.addressof(self._master)
        self._fmu_ns, self._status = ctypes.c_int64(), ctypes.c_int32()
        self._fmu_ns_ptr = ctypes.addressof(self._fmu_ns)
        self._status_ptr = ctypes.addressof(self._status)

    def step(self, contact: np.ndarray, start: np.ndarray, rail_start: np.ndarray,
             time_ns: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(outputs at the step end (N_OUTPUTS), predicted force at the step end (4, 4), seconds
        in the FMU's calls) of the step from `time_ns`: `contact` the contact buffer at its start
        (BUFFER_SIZE float64), `start` the outputs there, `rail_start` the rail offset and rate
        at the step start, C-contiguous (2, 4, 4)."""
        block = np.empty(v.N_OUTPUTS + 16)  # end and prediction in one allocation
        at = native.pointer(block)
        rc = self._fn(self._master_ptr, native.pointer(contact), native.pointer(start),
                      native.pointer(rail_start), time_ns, at,
                      at + 8 * v.N_OUTPUTS, self._fmu_ns_ptr, self._status_ptr)
        if rc:  # the FMU's own wording, as VehicleFMU's calls raise it
            what = do_step_call(time_ns * 1e-9) if rc == 2 else _STEP_FAILED[rc]
            self._fmu.check_status(self._status.value, what)
            raise VehicleFMUError(f"{what} failed (FMI status {self._status.value})")
        return block[:v.N_OUTPUTS], block[v.N_OUTPUTS:].reshape(4, 4), self._fmu_ns.value * 1e-9


class NativeReplyReader(p.ContactReplyReader):
    """ContactReplyReader whose `read_values` (the per-step path) is master_kernels.c's."""

    def __init__(self, run_id: str) -> None:
        super().__init__(run_id)
        if sys.byteorder != "little":
            raise RuntimeError("the compiled reply reader reads the protocol's little-endian values "
                               "as native doubles: not on this big-endian machine")
        self._fn = native.function("railcosim_read_reply")
        if self._fn is None:
            raise RuntimeError(f"the master kernels are not available: {native.status()}")
        self._flags_at, self._n_flags = _FLAGS.start, _FLAGS.stop - _FLAGS.start

    def read_values(self, data: bytes, step: int, time_ns: int, end_time_ns: int,
                    seq: int) -> ContactValues | None:
        header = self.expected_header(step, time_ns, end_time_ns, seq)
        if header is None:
            return None
        values = np.empty(BUFFER_SIZE)
        in_contact = np.empty(ARRAY_FIELDS["in_contact"], dtype=np.bool_)
        if not self._fn(data, len(data), header, p.HEADER_SIZE, BUFFER_SIZE, self._flags_at,
                        self._n_flags, native.pointer(values), native.pointer(in_contact)):
            return None
        return ContactValues(step, p.ns_to_s(time_ns), p.ns_to_s(end_time_ns), values, in_contact)
