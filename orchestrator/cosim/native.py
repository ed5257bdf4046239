"""The orchestrator's native kernels, compiled on first use into one library, loaded with ctypes:
the master's per-step ones (master_kernels.c): the FMU step with its inputs and prediction
(orchestrator/cosim/native_step.py) and the read of the contact reply awaited
(track_service.transport.protocol.ContactReplyReader). They are the only implementation of that work.

Built like the vehicle FMU: with the C compiler of the machine (`$CC`, else `cc`), cached by a
hash of the sources and flags under the railcosim cache directory (RAILCOSIM_CACHE, else
$XDG_CACHE_HOME/railcosim or ~/.cache/railcosim, as vehicle_fmu.build), so a machine compiles
it once (~0.5 s). The vehicle FMU needs that compiler anyway, so there is no Python fallback:
whatever goes wrong (no compiler, a failed build, not POSIX, a big-endian machine) raises
`KernelBuildError`, a CommandError: the command line prints it as its one error line.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
import tempfile
import types
from pathlib import Path
from typing import Any

from orchestrator.errors import CommandError
from vehicle_fmu.build import cache_dir  # the one railcosim cache, beside the FMU builds

SOURCES = (Path(__file__).with_name("master_kernels.c"),)
# -ffp-contract=off: no fused multiply-adds, every operation rounded as numpy and Python round it
_FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror")
_I64, _PTR, _F64 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
_SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "railcosim_master_step": (_I64, [_PTR, _PTR, _PTR, _PTR, _I64, _PTR, _PTR, _PTR, _PTR]),
    "railcosim_read_reply": (
        _I64,
        [ctypes.c_char_p, _I64, ctypes.c_char_p, _I64, _I64, _I64, _I64, _PTR, _PTR],
    ),
}
# Called with the GIL kept (as VehicleFMU binds the FMU's per-step functions: a step of tens of µs
# that lets a Zenoh callback thread take the GIL makes the stepping thread wait far longer).
_state: dict[str, Any] = {}


class KernelBuildError(CommandError):
    """The master kernels cannot be built or loaded here: the run cannot step."""


def library_path() -> Path:
    digest = hashlib.sha256(
        b"".join(src.read_bytes() for src in SOURCES) + " ".join(_FLAGS).encode()
    ).hexdigest()
    return cache_dir() / "native" / digest[:16] / "librailcosim_kernels.so"


def _build(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
    os.close(fd)
    try:
        proc = subprocess.run(
            [os.environ.get("CC", "cc"), *_FLAGS, "-o", tmp, *map(str, SOURCES), "-lm"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        if proc.returncode != 0:
            names = " and ".join(src.name for src in SOURCES)
            raise OSError(f"compiling {names} failed:\n{proc.stderr.strip()}")
        os.replace(tmp, path)  # atomic: concurrent builds (sweep workers) each rename a whole file
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load() -> Any:
    if sys.byteorder != "little":  # railcosim_read_reply copies the wire's values as native doubles
        raise OSError(
            "they read the protocol's little-endian values as native doubles: not on this big-endian machine"
        )
    if os.name != "posix":
        raise OSError("only built on POSIX systems")
    path = library_path()
    if not path.exists():
        _build(path)
    kept = ctypes.PyDLL(str(path))
    functions = {}
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(kept, name)
        fn.restype, fn.argtypes = restype, argtypes
        functions[name] = fn
    return types.SimpleNamespace(**functions)


def function(name: str) -> Any:
    """One kernel of master_kernels.c (built and loaded on first use); raises KernelBuildError."""
    if "lib" not in _state:
        try:
            _state["lib"] = _load()
        except (OSError, subprocess.SubprocessError, AttributeError) as exc:
            names = " and ".join(src.name for src in SOURCES)
            raise KernelBuildError(f"the master kernels ({names}) cannot be built: {exc}") from None
    return getattr(_state["lib"], name)


def pointer(a: Any) -> int:
    """The address of a numpy array's data (for the kernels' pointer arguments). Through the
    buffer protocol where the array lends a writable contiguous one (~0.5 µs; the master calls
    this a few times a step), else from `__array_interface__` (~2 µs: it builds a dict)."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError, BufferError):
        return int(a.__array_interface__["data"][0])
