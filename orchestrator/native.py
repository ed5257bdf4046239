"""The orchestrator's native kernels, compiled on first use into one library, loaded with ctypes:
the master's per-step ones (master_kernels.c).

Each is the exact counterpart of Python code that stays as the fallback: the FMU step with its
inputs and prediction and the read of the contact reply awaited (orchestrator/native_step.py).
Built like the vehicle FMU: with the C compiler of the machine (`$CC`, else `cc`), cached by a
hash of the sources and flags under the railcosim cache directory (RAILCOSIM_CACHE, else
$XDG_CACHE_HOME/railcosim or ~/.cache/railcosim, as vehicle_fmu.build), so a machine compiles
it once (~0.5 s). Whatever goes wrong (no compiler, a failed build, not POSIX,
RAILCOSIM_NATIVE=0) the Python code runs instead, which gives the same trajectory; `status()`
says which one runs and why.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import subprocess
import tempfile
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vehicle_fmu.build import cache_dir  # the one railcosim cache, beside the FMU builds

SOURCES = (Path(__file__).with_name("master_kernels.c"),)
# -ffp-contract=off: no fused multiply-adds, every operation rounded as numpy and Python round it
_FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra",
          "-Werror")
_I64, _PTR, _F64 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
_SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "railcosim_master_step": (_I64, [_PTR, _PTR, _PTR, _PTR, _I64, _PTR, _PTR, _PTR, _PTR]),
    "railcosim_read_reply": (_I64, [ctypes.c_char_p, _I64, ctypes.c_char_p, _I64, _I64, _I64,
                                    _I64, _PTR, _PTR]),
}
# Called with the GIL kept (as VehicleFMU binds the FMU's per-step functions: a step of tens of µs
# that lets a Zenoh callback thread take the GIL makes the stepping thread wait far longer).
_state: dict[str, Any] = {}


def library_path() -> Path:
    digest = hashlib.sha256(b"".join(src.read_bytes() for src in SOURCES)
                            + " ".join(_FLAGS).encode()).hexdigest()
    return cache_dir() / "native" / digest[:16] / "librailcosim_kernels.so"


def _build(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
    os.close(fd)
    try:
        proc = subprocess.run([os.environ.get("CC", "cc"), *_FLAGS, "-o", tmp,
                               *map(str, SOURCES), "-lm"],
                              capture_output=True, text=True, timeout=120)
        if proc.returncode != 0:
            names = " and ".join(src.name for src in SOURCES)
            raise OSError(f"compiling {names} failed:\n{proc.stderr.strip()}")
        os.replace(tmp, path)  # atomic: concurrent builds (sweep workers) each rename a whole file
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load() -> Any:
    if os.environ.get("RAILCOSIM_NATIVE", "1") == "0":
        raise OSError("disabled by RAILCOSIM_NATIVE=0")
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


def library() -> Any:
    """The loaded library (functions as in _SIGNATURES), or None (`status()` says why)."""
    if "lib" not in _state:
        try:
            _state["lib"], _state["status"] = _load(), "native"
        except (OSError, subprocess.SubprocessError, AttributeError) as exc:
            _state["lib"], _state["status"] = None, f"python ({exc})"
    return _state["lib"]


def function(name: str) -> Any:
    """One kernel (master_kernels.c), or None."""
    lib = library()
    return None if lib is None else getattr(lib, name)


def status() -> str:
    """'native', or 'python (the reason)'."""
    library()
    return str(_state["status"])


def pointer(a: Any) -> int:
    """The address of a numpy array's data (for the kernels' pointer arguments). Through the
    buffer protocol where the array lends a writable contiguous one (~0.5 µs; the master calls
    this a few times a step), else from `__array_interface__` (~2 µs: it builds a dict)."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError, BufferError):
        return int(a.__array_interface__["data"][0])


@contextlib.contextmanager
def python_only() -> Iterator[None]:
    """Run the Python fallbacks inside the block (tests compare them with the kernels)."""
    saved = dict(_state)
    _state.update(lib=None, status="python (python_only)")
    try:
        yield
    finally:
        _state.clear()
        _state.update(saved)
