"""Load and step the vehicle FMU (FMI 3.0 or 2.0) with FMPy.

FMPy instantiates and initialises the FMU; the per-step calls (set inputs, doStep, get outputs)
go straight to the shared library with preallocated ctypes arrays, because FMPy's pythonic
getters allocate new arrays on every call.

An FMU that cannot be loaded (not a zip, no or broken modelDescription.xml, no binary for this
platform and no sources to build one, refused instantiation) is one VehicleFMUError naming the
FMU's file, and leaves no extracted copy behind.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import shutil
import tempfile
import uuid
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import fmpy
import numpy as np
from fmpy import extract, read_model_description
from fmpy.model_description import ModelDescription, ValidationError

from vehicle_fmu import variables as v

FMI_OK, FMI_WARNING = 0, 1
# what a failed per-step call is called in its error (compiled callers raise the same words)
SETTING_INPUTS, READING_OUTPUTS = "setting the inputs", "reading the outputs"


def do_step_call(time_s: float) -> str:
    return f"doStep at t = {time_s:.9g} s"


class RawCalls(NamedTuple):
    """The raw hot path of a VehicleFMU: FMI version, instance, the addresses of its
    set/get Float64 (fmi2: Real) and doStep functions, of the input and output value-reference
    arrays, and the input and output buffers (N_INPUTS, N_OUTPUTS float64)."""

    fmi_version: int
    instance: int
    set_fn: int
    get_fn: int
    step_fn: int
    in_vrs: int
    out_vrs: int
    inputs: np.ndarray
    outputs: np.ndarray


class VehicleFMUError(RuntimeError):
    """An FMU call failed, or the FMU cannot be loaded; the message carries what the FMU logged."""


_CORRUPT = (zipfile.BadZipFile, zlib.error, EOFError)  # what a damaged zip raises on reading
_EXPORT_AGAIN = "copy or export the FMU again"


def fmi_version_of(path: str | Path) -> str:
    """The fmiVersion of the FMU at `path`, after checking it is a zip archive with a well-formed
    modelDescription.xml; anything else is a VehicleFMUError naming `path` and what to do."""
    from lxml import etree

    path = Path(path)
    if not path.is_file():
        raise VehicleFMUError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise VehicleFMUError(f"{path} is an empty file, not an FMU: {_EXPORT_AGAIN}")
    if not zipfile.is_zipfile(path):
        raise VehicleFMUError(
            f"{path} is not an FMU: it is not a zip archive (or a truncated one); {_EXPORT_AGAIN}"
        )
    try:
        with zipfile.ZipFile(path) as zf:
            if "modelDescription.xml" not in zf.namelist():
                raise VehicleFMUError(
                    f"{path} is not an FMU: its zip has no modelDescription.xml at the top level "
                    "(zip the FMU folder's contents, not the folder)"
                )
            xml = zf.read("modelDescription.xml")
    except _CORRUPT as exc:
        raise VehicleFMUError(f"{path} is a corrupt zip archive ({exc}): {_EXPORT_AGAIN}") from None
    try:
        root = etree.fromstring(xml, base_url="modelDescription.xml")
    except etree.XMLSyntaxError as exc:
        raise VehicleFMUError(
            f"{path}: its modelDescription.xml is not well-formed XML ({exc}): fix it or export the FMU again"
        ) from None
    version = root.get("fmiVersion")
    if not version:
        raise VehicleFMUError(
            f"{path}: its modelDescription.xml has no fmiVersion: fix it or export the FMU again"
        )
    return version


def read_description(path: str | Path) -> ModelDescription:
    """The model description of the FMU at `path`, read from the zip (so errors name the FMU, not
    an extracted copy); a file that is no readable FMU is a VehicleFMUError."""
    fmi_version_of(path)
    try:
        return read_model_description(str(path))
    except ValidationError as exc:
        more = f" ({len(exc.problems)} problems in all)" if len(exc.problems) > 1 else ""
        raise VehicleFMUError(
            f"{path}: its modelDescription.xml is not a valid FMI model "
            f"description: {exc.problems[0].rstrip('.')}{more}; fix it or export "
            "the FMU again"
        ) from None
    except _CORRUPT as exc:
        raise VehicleFMUError(f"{path} is a corrupt zip archive ({exc}): {_EXPORT_AGAIN}") from None
    except Exception as exc:  # FMPy's own checks (e.g. an unsupported FMI version)
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise VehicleFMUError(f"{path}: its model description cannot be read: {first}") from None


def platform_dir(fmi_version: int) -> str:
    """The binaries/ folder of this platform (FMI 3 names it by a tuple, FMI 2 by a word)."""
    return fmpy.platform_tuple if fmi_version == 3 else fmpy.platform


class VehicleFMU:
    """One instance of the vehicle FMU, from instantiation to free.

    Typical use: ``fmu = VehicleFMU(path); fmu.set_parameters({...}); fmu.initialize();``
    then per step ``fmu.set_inputs(x); fmu.do_step(t, h); y = fmu.outputs()``.
    """

    def __init__(
        self,
        fmu_path: str | Path | None = None,
        fmi_version: int | None = None,
        instance_name: str = "vehicle",
    ) -> None:
        if fmu_path is None:
            from vehicle_fmu.build import build_fmu

            fmu_path = build_fmu(fmi_version or 3)
        self.path = Path(fmu_path)
        self.log: list[str] = []
        self._time = 0.0
        self._fmu: Any = None
        md = read_description(self.path)
        self.model_description = md
        self.fmi_version = 3 if md.fmiVersion.startswith("3") else 2
        if fmi_version is not None and fmi_version != self.fmi_version:
            raise ValueError(f"{self.path} is an FMI {md.fmiVersion} FMU, not FMI {fmi_version}")
        if md.coSimulation is None:
            raise VehicleFMUError(
                f"{self.path} does not support co-simulation: export it as a co-simulation FMU"
            )
        self.vr = {var.name: var.valueReference for var in md.modelVariables}
        self._unzip_dir = Path(tempfile.mkdtemp(prefix="railcosim-"))
        try:
            self._load(md, instance_name)
        except BaseException as exc:
            self.close()  # the extracted copy goes whatever failed
            if isinstance(exc, VehicleFMUError) or not isinstance(exc, Exception):
                raise
            # the message of a library that failed to load names the extracted copy: say where
            # in the FMU instead
            where = str(exc).replace(f"{self._unzip_dir}{os.sep}", "")
            raise VehicleFMUError(f"{self.path}: loading the FMU failed: {where}") from exc
        self._initialized = False

    def _load(self, md: ModelDescription, instance_name: str) -> None:
        try:
            extract(str(self.path), str(self._unzip_dir))
        except _CORRUPT as exc:
            raise VehicleFMUError(f"{self.path} is a corrupt zip archive ({exc}): {_EXPORT_AGAIN}") from None
        self._ensure_binary(md)
        kwargs: dict[str, Any] = dict(
            guid=md.guid,
            unzipDirectory=str(self._unzip_dir),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        cwd = os.getcwd()
        try:  # FMPy changes into the binary's folder to load it, and stays there if that fails
            if self.fmi_version == 3:
                from fmpy.fmi3 import FMU3Slave

                fmu: Any = FMU3Slave(**kwargs)
            else:
                from fmpy.fmi2 import FMU2Slave

                fmu = FMU2Slave(**kwargs)
        finally:
            os.chdir(cwd)
        try:
            if self.fmi_version == 3:
                fmu.instantiate(logMessage=self._log3)
            else:
                fmu.instantiate(callbacks=self._fmi2_callbacks())
        except Exception:
            fmu.freeLibrary()
            said = f"it logged: {self.log[-1]}" if self.log else "it logged nothing"
            raise VehicleFMUError(
                f"{self.path}: the FMU refused to be instantiated ({said}); "
                "export the FMU again or ask its author"
            ) from None
        self._fmu = fmu
        self._prepare_raw_calls()

    def _fmi2_callbacks(self) -> Any:
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        addLoggerProxy(ctypes.byref(self._callbacks))
        return self._callbacks

    def _ensure_binary(self, md: ModelDescription) -> None:
        """A binary for this platform in the extracted FMU: its own, else one built from its C
        sources the way vehicle_fmu/build.py builds the built-in FMU (FMPy's CMake project),
        cached by the FMU file's hash so a sweep over a source FMU compiles it once."""
        from vehicle_fmu.build import cache_dir

        where = platform_dir(self.fmi_version)
        binaries = self._unzip_dir / "binaries" / where
        if (binaries / (md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)).is_file():
            return
        if not md.buildConfigurations:
            raise VehicleFMUError(
                f"{self.path} has no binary for {where} and no C sources to build "
                f"one: export it with a binary for {where} or as a source FMU"
            )
        digest = hashlib.sha256(self.path.read_bytes()).hexdigest()
        cached = cache_dir() / "fmu-binaries" / digest[:16] / where
        if cached.is_dir():
            shutil.copytree(cached, binaries, dirs_exist_ok=True)
            return
        self._build_binary(where)
        staged = cached.with_name(f"{where}.{uuid.uuid4().hex}.part")
        try:
            shutil.copytree(binaries, staged)
            staged.rename(cached)  # atomic: a concurrent load sees all of it or nothing
        except OSError:  # cached first by another process, or an unwritable cache: load on
            shutil.rmtree(staged, ignore_errors=True)

    def _build_binary(self, where: str) -> None:
        """Compile the extracted FMU's sources into its binaries/ folder: FMPy's CMake project and
        the cmake and first-error reading of vehicle_fmu/build.py, without its -Werror (not our
        sources)."""
        from vehicle_fmu.build import build_with_cmake, first_error

        failed = f"{self.path} has no binary for {where}, and building one from its C sources failed"
        with tempfile.TemporaryDirectory(prefix="railcosim-build-") as build:
            log = Path(build) / "build.log"
            try:  # as the project's FMU (libm linked), without its -Werror: not our sources
                built = build_with_cmake(
                    Path(self._unzip_dir),
                    Path(build),
                    log,
                    {"CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm"},
                    all_warnings=False,
                )
            except Exception as exc:  # no cmake, or FMPy's reading of the build description
                raise VehicleFMUError(f"{failed}: {exc}") from None
            if not built:
                # named from the FMU's top (sources/model.c:12:5), not the extracted copy
                error = first_error(log.read_text(errors="replace"), Path(self._unzip_dir))
                raise VehicleFMUError(
                    f"{failed}: {error}; fix the sources or export the FMU with a binary for {where}"
                ) from None

    # logging -------------------------------------------------------------------------------
    def _log3(self, env: object, status: int, category: bytes, message: bytes) -> None:
        self.log.append(message.decode("utf-8", "replace"))

    def _log2(self, env: object, name: bytes, status: int, category: bytes, message: bytes) -> None:
        self.log.append(message.decode("utf-8", "replace"))

    def check_status(self, status: int, what: str) -> None:
        """Raise VehicleFMUError, with the FMU's last log message, for a status worse than warning."""
        if status > FMI_WARNING:
            detail = self.log[-1] if self.log else "no message"
            raise VehicleFMUError(f"{what} failed: {detail}")

    def _call(self, what: str, func: Any, *args: Any) -> Any:
        """Call an FMPy wrapper, turning its exception into one that says what the FMU logged."""
        try:
            return func(*args)
        except Exception as exc:
            if isinstance(exc, VehicleFMUError):
                raise
            detail = self.log[-1] if self.log else str(exc)
            raise VehicleFMUError(f"{what} failed: {detail}") from exc

    # raw hot path -------------------------------------------------------------------------
    def _prepare_raw_calls(self) -> None:
        # The per-step functions are bound through PyDLL, which keeps the GIL during the call:
        # a step takes tens of µs, and releasing the GIL for it lets another Python thread (a
        # Zenoh callback, a recorder) take it and make the stepping thread wait far longer.
        dll = ctypes.PyDLL(self._fmu.dll._name)
        c_p, c_size, c_double, c_bool = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double, ctypes.c_bool
        p_vr, p_double = ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(ctypes.c_double)
        if self.fmi_version == 3:
            self._set_raw, self._get_raw = dll.fmi3SetFloat64, dll.fmi3GetFloat64
            for f in (self._set_raw, self._get_raw):
                f.argtypes, f.restype = [c_p, p_vr, c_size, p_double, c_size], ctypes.c_int
            self._step_raw = dll.fmi3DoStep
            p_bool = ctypes.POINTER(c_bool)
            self._step_raw.argtypes = [c_p, c_double, c_double, c_bool, p_bool, p_bool, p_bool, p_double]
        else:
            self._set_raw, self._get_raw = dll.fmi2SetReal, dll.fmi2GetReal
            for f in (self._set_raw, self._get_raw):
                f.argtypes, f.restype = [c_p, p_vr, c_size, p_double], ctypes.c_int
            self._step_raw = dll.fmi2DoStep
            self._step_raw.argtypes = [c_p, c_double, c_double, ctypes.c_int]
        self._step_raw.restype = ctypes.c_int
        self._dll_keepalive = dll
        self._instance = self._fmu.component
        vr_type = ctypes.c_uint32
        self._in_vrs = (vr_type * v.N_INPUTS)(*range(v.VR_INPUT_BASE, v.VR_INPUT_BASE + v.N_INPUTS))
        self._out_vrs = (vr_type * v.N_OUTPUTS)(*range(v.VR_OUTPUT_BASE, v.VR_OUTPUT_BASE + v.N_OUTPUTS))
        self._inputs = np.zeros(v.N_INPUTS)
        self._outputs = np.zeros(v.N_OUTPUTS)
        self._in_ptr = self._inputs.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._out_ptr = self._outputs.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        if self.fmi_version == 3:
            self._bool = ctypes.c_bool()
            self._last = ctypes.c_double()

    def raw_calls(self) -> RawCalls:
        """What compiled code needs to make the per-step calls itself (orchestrator/cosim/native_step.py):
        the same entry points, instance and buffers `set_inputs`, `do_step` and `outputs` use."""

        def address(f: Any) -> int:
            return int(ctypes.cast(f, ctypes.c_void_p).value or 0)

        return RawCalls(
            self.fmi_version,
            int(self._instance or 0),
            address(self._set_raw),
            address(self._get_raw),
            address(self._step_raw),
            ctypes.addressof(self._in_vrs),
            ctypes.addressof(self._out_vrs),
            self._inputs,
            self._outputs,
        )

    @property
    def inputs(self) -> np.ndarray:
        """The input buffer (N_INPUTS values, INPUT_NAMES order); write into it, then set_inputs()."""
        return self._inputs

    def set_inputs(self, values: np.ndarray | None = None) -> None:
        if values is not None:
            self._inputs[:] = values
        if self.fmi_version == 3:
            status = self._set_raw(self._instance, self._in_vrs, v.N_INPUTS, self._in_ptr, v.N_INPUTS)
        else:
            status = self._set_raw(self._instance, self._in_vrs, v.N_INPUTS, self._in_ptr)
        self.check_status(status, SETTING_INPUTS)

    def outputs(self) -> np.ndarray:
        """Displacements, velocities and accelerations (75 values, OUTPUT_NAMES order).

        The array is reused by the next call: copy it to keep it."""
        if self.fmi_version == 3:
            status = self._get_raw(self._instance, self._out_vrs, v.N_OUTPUTS, self._out_ptr, v.N_OUTPUTS)
        else:
            status = self._get_raw(self._instance, self._out_vrs, v.N_OUTPUTS, self._out_ptr)
        self.check_status(status, READING_OUTPUTS)
        return self._outputs

    def do_step(self, time_s: float, step_s: float) -> None:
        if self.fmi_version == 3:
            b = ctypes.byref(self._bool)
            status = self._step_raw(self._instance, time_s, step_s, True, b, b, b, ctypes.byref(self._last))
        else:
            status = self._step_raw(self._instance, time_s, step_s, True)
        self.check_status(status, do_step_call(time_s))
        self._time = time_s + step_s

    # set-up ---------------------------------------------------------------------------------
    def set_parameters(self, parameters: Mapping[str, float]) -> None:
        """Set FMU parameters by name (before initialize). `substeps` is the integer one."""
        for name, value in parameters.items():
            if name not in self.vr:
                raise VehicleFMUError(f"the vehicle FMU {self.path} has no parameter '{name}'")
            if name == v.SUBSTEPS_NAME:
                if int(value) != value:
                    raise ValueError(f"substeps must be an integer, got {value}")
                setter = self._fmu.setInt32 if self.fmi_version == 3 else self._fmu.setInteger
                self._call(f"setting '{name}'", setter, [self.vr[name]], [int(value)])
            else:
                setter = self._fmu.setFloat64 if self.fmi_version == 3 else self._fmu.setReal
                self._call(f"setting '{name}'", setter, [self.vr[name]], [float(value)])

    def initialize(self, start_time_s: float = 0.0) -> None:
        """Enter and exit initialisation; the current inputs are the state at start_time_s."""
        self.set_inputs()
        if self.fmi_version == 3:
            self._call("initialisation", self._fmu.enterInitializationMode, None, start_time_s)
            self._call("initialisation", self._fmu.exitInitializationMode)
        else:
            self._call("initialisation", self._fmu.setupExperiment, None, start_time_s)
            self._call("initialisation", self._fmu.enterInitializationMode)
            self._call("initialisation", self._fmu.exitInitializationMode)
        self._initialized = True
        self._time = start_time_s

    def get_float64(self, names: list[str]) -> np.ndarray:
        getter = self._fmu.getFloat64 if self.fmi_version == 3 else self._fmu.getReal
        return np.array(self._call("reading variables", getter, [self.vr[n] for n in names]))

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The assembled M, C, K (25x25, DOF order) — FMI 3 calculated parameters."""
        if self.fmi_version != 3:
            raise VehicleFMUError("M, C, K are array variables of the FMI 3 build only")
        n = v.N_DOF * v.N_DOF
        mats = [
            np.array(self._call(f"reading {name}", self._fmu.getFloat64, [self.vr[name]], n))
            for name in ("M", "C", "K")
        ]
        return tuple(m.reshape(v.N_DOF, v.N_DOF) for m in mats)  # type: ignore[return-value]

    # FMU state ------------------------------------------------------------------------------
    def get_state(self) -> object:
        return self._call("getting the FMU state", self._fmu.getFMUState)

    def set_state(self, state: object) -> None:
        self._call("setting the FMU state", self._fmu.setFMUState, state)

    def free_state(self, state: object) -> None:
        self._call("freeing the FMU state", self._fmu.freeFMUState, state)

    def serialize_state(self, state: object) -> bytes:
        return bytes(self._call("serialising the FMU state", self._fmu.serializeFMUState, state))

    def deserialize_state(self, data: bytes) -> object:
        return self._call("deserialising the FMU state", self._fmu.deserializeFMUState, data)

    # tear-down ------------------------------------------------------------------------------
    def close(self) -> None:
        fmu, self._fmu = getattr(self, "_fmu", None), None
        if fmu is not None:
            with contextlib.suppress(Exception):  # terminate after an error status may fail
                fmu.terminate()
            fmu.freeInstance()
        if getattr(self, "_unzip_dir", None) is not None:
            shutil.rmtree(self._unzip_dir, ignore_errors=True)

    def __enter__(self) -> VehicleFMU:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
