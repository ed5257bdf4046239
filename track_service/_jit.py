"""The one way the track service compiles its hot-path kernels (numba).

`kernel` is `numba.njit` with
- `cache=True`: machine code is written next to the source (`__pycache__/*.nbi|nbc`) or, if that
  directory is not writable, to numba's user-wide cache (`$XDG_CACHE_HOME/numba`, or
  `NUMBA_CACHE_DIR` when set), so a machine compiles each kernel once; when no cache directory is
  writable at all, numba refuses caching at decoration time and the kernel is compiled in every
  process instead (never an import error);
- `error_model="numpy"`: IEEE division (x/0 = inf) instead of Python's ZeroDivisionError, the
  semantics the numpy formulas had;
- no fastmath: the arithmetic is evaluated as written, so results are reproducible bit for bit.

Cache staleness: numba keys a cached kernel on the content of the file that defines it, not on
the files it calls into, so a kernel only calls kernels of its own module. Changing the options
below needs `find track_service -name '*.nb[ic]' -delete` (they are not part of the key).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])
_OPTIONS: dict[str, Any] = {"error_model": "numpy"}


def kernel(func: F) -> F:
    """Compile `func` lazily (at its first call) with the options above."""
    try:
        return njit(cache=True, **_OPTIONS)(func)  # type: ignore[no-any-return]
    except RuntimeError:  # "cannot cache function …: no locator available": compile per process
        return njit(**_OPTIONS)(func)  # type: ignore[no-any-return]
