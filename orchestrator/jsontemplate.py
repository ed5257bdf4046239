"""Fast JSON messages: a message is serialised once into a byte template with slots, and each step
only fills the slots with number tokens.

Why: json.dumps of a dict with a few hundred floats costs ~200 µs here (float repr is slow) and a
fresh dict per message per step is churn (persistent dicts + orjson measured 56 µs per step
against ~40 µs for this). Instead, every number of a step is formatted by ONE orjson call on one
float64 vector (shortest round-trip text, NaN/inf → null), split into tokens, and each message
is its constant pieces joined with its tokens. Keys, frame ids and limits are literal text.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import numpy as np
import orjson

_SLOT_TEXT = "\u27e8slot:{}\u27e9"  # ⟨slot:N⟩: never produced by our own keys or values
_SLOT_BYTES = re.compile(rb'"\xe2\x9f\xa8slot:(\d+)\xe2\x9f\xa9"')


@dataclass(frozen=True)
class Slot:
    """A placeholder for token number `index` of the step's token list."""

    index: int

    def __str__(self) -> str:
        return _SLOT_TEXT.format(self.index)


def _with_slot_text(obj: Any) -> Any:
    if isinstance(obj, Slot):
        return str(obj)
    if isinstance(obj, Mapping):
        return {k: _with_slot_text(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_with_slot_text(v) for v in obj]
    return obj


class JsonTemplate:
    """A JSON object with `Slot`s; `fill(tokens)` gives the bytes with each slot's token inserted.

    The constant pieces between slots sit at the even places of a list whose odd places `fill`
    overwrites with the step's tokens before one join (cheaper than `bytes %`, which re-parses
    the format every call). Not thread-safe: one template per writer thread.
    """

    def __init__(self, skeleton: Mapping[str, Any]) -> None:
        raw = orjson.dumps(_with_slot_text(skeleton), option=orjson.OPT_SERIALIZE_NUMPY)
        parts = _SLOT_BYTES.split(raw)  # constant, slot index, constant, ..., constant
        self.slot_indices: tuple[int, ...] = tuple(int(i) for i in parts[1::2])
        # the constant text before, between and after the slots (one more than slots)
        self.constants: tuple[bytes, ...] = tuple(parts[0::2])
        self._pieces: list[bytes | None] = list(parts)
        self._pieces[1::2] = [None] * len(self.slot_indices)
        self._constant = raw if not self.slot_indices else None
        self._same: int | None = None  # every slot the same token (a timestamp): plain join
        if self.slot_indices and len(set(self.slot_indices)) == 1:
            self._same = self.slot_indices[0]
            self._constant_pieces = parts[0::2]
        if len(self.slot_indices) == 1:  # itemgetter of one index returns the item, not a 1-tuple
            only = self.slot_indices[0]
            self._getter: Any = lambda tokens: (tokens[only],)
        elif self.slot_indices:
            self._getter = itemgetter(*self.slot_indices)

    def fill(self, tokens: Sequence[bytes]) -> bytes:
        if self._constant is not None:
            return self._constant
        if self._same is not None:
            return tokens[self._same].join(self._constant_pieces)
        pieces = self._pieces
        pieces[1::2] = self._getter(tokens)
        return b"".join(pieces)  # type: ignore[arg-type]


def number_tokens(values: np.ndarray) -> list[bytes]:
    """JSON text of every element of a 1-D float64 array (non-finite values become null)."""
    return orjson.dumps(values, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")


def nest(paths: Iterable[str], leaves: Iterable[Any]) -> dict[str, Any]:
    """{"a.b": 1, "a.c": 2} style dotted paths and their leaves as a nested dict."""
    root: dict[str, Any] = {}
    for path, leaf in zip(paths, leaves, strict=True):
        *parents, key = path.split(".")
        node = root
        for p in parents:
            node = node.setdefault(p, {})
        node[key] = leaf
    return root


def merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge `extra` into `base` (in place) and return it."""
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            merge(base[key], value)
        else:
            base[key] = value
    return base
