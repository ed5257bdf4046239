"""The recording's one native helper (recfill.c), compiled on first use and loaded with ctypes.

Built like the vehicle FMU: with the C compiler of the machine (`$CC`, else `cc`), cached by a
hash of the source under the railcosim cache directory (RAILCOSIM_CACHE, else
$XDG_CACHE_HOME/railcosim or ~/.cache/railcosim, as vehicle_fmu.build), so a machine compiles it
once (~0.1 s). Whatever goes wrong (no compiler, a failed build, not POSIX, RAILCOSIM_NATIVE=0)
the recording uses the Python formatter instead, which writes the same bytes; `status()` says
which one runs and why.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

SOURCE = Path(__file__).with_name("recfill.c")
_FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror")
_state: dict[str, Any] = {}


def cache_dir() -> Path:
    """RAILCOSIM_CACHE if set, else the XDG cache directory (~/.cache/railcosim)."""
    if os.environ.get("RAILCOSIM_CACHE"):
        return Path(os.environ["RAILCOSIM_CACHE"])
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "railcosim"


def library_path() -> Path:
    digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(_FLAGS).encode()).hexdigest()
    return cache_dir() / "native" / digest[:16] / "librecfill.so"


def _build(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
    os.close(fd)
    try:
        proc = subprocess.run([os.environ.get("CC", "cc"), *_FLAGS, "-o", tmp, str(SOURCE)],
                              capture_output=True, text=True, timeout=120)
        if proc.returncode != 0:
            raise OSError(f"compiling {SOURCE.name} failed:\n{proc.stderr.strip()}")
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
    fn = ctypes.CDLL(str(path)).railcosim_fill_records
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    fn.restype = i64
    fn.argtypes = [ctypes.c_char_p, i64, i64,            # text, text_len, n_numbers
                   ptr, i64, ctypes.c_char_p, ptr, ptr,  # ops, n_ops, pool, const_off, const_len
                   ptr, i64,                             # flags, n_flags
                   ctypes.c_char_p, ptr,                 # whole, whole_off
                   ptr, i64,                             # channels, n_msgs
                   ptr, ptr, i64,                        # log_times, sequences, n_steps
                   ptr, ptr, i64, ptr, ptr]              # tok, out, out_cap, rec_off, rec_len
    return fn


def fill_records() -> Any:
    """The C function (see recfill.c), or None where it cannot be had (`status()` says why)."""
    if "fn" not in _state:
        try:
            _state["fn"], _state["status"] = _load(), "native"
        except (OSError, subprocess.SubprocessError, AttributeError) as exc:
            _state["fn"], _state["status"] = None, f"python ({exc})"
    return _state["fn"]


def status() -> str:
    """'native', or 'python (the reason)'."""
    fill_records()
    return str(_state["status"])
