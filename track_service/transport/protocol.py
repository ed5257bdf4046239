"""Binary wire format of the track service, version 2 (documented in docs/protocol.md).

Every message is a 48-byte header followed by a body whose layout is fixed by the message kind.
All numbers are little-endian; arrays are float64 in C (row-major) order. Decoders check
everything and raise a `ProtocolError` subclass that says what was wrong; each subclass maps to
the `ErrorCode` the service puts in its error reply.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from collections.abc import Mapping
from enum import IntEnum
from functools import lru_cache
from typing import Any, ClassVar, NamedTuple

import numpy as np

from track_service.result import ARRAY_FIELDS, BOOL_FIELDS, FIELD_SLICES, ContactResult, ContactValues

MAGIC = b"RCTS"
VERSION = 3  # docs/protocol.md §7: what changed from 1 and 2
# magic, version, kind, run digest (fixed per run and kind), then step, time_ns, end_time_ns,
# seq, body size: the per-step readers compare the first part and unpack the rest
_PREFIX = struct.Struct("<4sHHQ")
_REST = struct.Struct("<QqqII")
HEADER = struct.Struct(_PREFIX.format + _REST.format[1:])  # "<4sHHQQqqII", 48 B
HEADER_SIZE = HEADER.size  # 48, so float64 bodies start 8-byte aligned
F64 = np.dtype("<f8")


class Kind(IntEnum):
    CONFIGURE_REQUEST = 1
    CONFIGURE_REPLY = 2
    CONTACT_REQUEST = 3
    CONTACT_REPLY = 4
    ERROR_REPLY = 5
    IRREGULARITY = 6
    VEHICLE_STATE = 7


class ErrorCode(IntEnum):
    BAD_MAGIC = 1
    BAD_VERSION = 2
    BAD_KIND = 3
    BAD_SIZE = 4
    NON_FINITE = 5
    BAD_VALUE = 6
    RUN_MISMATCH = 7
    OUT_OF_ORDER = 8
    NOT_CONFIGURED = 9
    BAD_CONFIG = 10
    MODEL_FAILED = 11
    RATE_LIMITED = 12  # added 2026-12-18: more requests of a run than its rate bound
    OVERLOADED = 13  # added 2026-12-18: the service is at its bound of runs or pending configures


class ProtocolError(ValueError):
    """A message that does not follow the protocol; `code` is what the error reply carries."""

    code: ClassVar[ErrorCode]


class BadMagicError(ProtocolError):
    code = ErrorCode.BAD_MAGIC


class BadVersionError(ProtocolError):
    code = ErrorCode.BAD_VERSION


class BadKindError(ProtocolError):
    code = ErrorCode.BAD_KIND


class BadSizeError(ProtocolError):
    code = ErrorCode.BAD_SIZE


class NonFiniteError(ProtocolError):
    code = ErrorCode.NON_FINITE


class BadValueError(ProtocolError):
    code = ErrorCode.BAD_VALUE


class RunIdMismatchError(ProtocolError):
    code = ErrorCode.RUN_MISMATCH


class FieldLayout(NamedTuple):
    name: str
    shape: tuple[int, ...]
    offset: int  # bytes from the start of the message
    size: int  # bytes


def _layout(fields: list[tuple[str, tuple[int, ...]]]) -> tuple[FieldLayout, ...]:
    out, offset = [], HEADER_SIZE
    for name, shape in fields:
        size = math.prod(shape) * F64.itemsize
        out.append(FieldLayout(name, shape, offset, size))
        offset += size
    return tuple(out)


# Bodies: the order of these tuples is the order on the wire.
REQUEST_LAYOUT = _layout([("displacement", (4, 4)), ("velocity", (4, 4))])
# Frozen copy of ContactResult.ARRAY_FIELDS: a change there must not silently change the wire.
_REPLY_FIELDS: list[tuple[str, tuple[int, ...]]] = [
    ("normal_force_N", (4, 2)),
    ("longitudinal_force_N", (4, 2)),
    ("lateral_force_N", (4, 2)),
    ("spin_moment_Nm", (4, 2)),
    ("creepage_longitudinal", (4, 2)),
    ("creepage_lateral", (4, 2)),
    ("creepage_spin_per_m", (4, 2)),
    ("semi_axis_a_m", (4, 2)),
    ("semi_axis_b_m", (4, 2)),
    ("saturation", (4, 2)),
    ("in_contact", (4, 2)),
    ("generalized_force", (4, 4)),
    ("stiffness_jacobian", (4, 4, 4)),
    ("damping_jacobian", (4, 4, 4)),
    ("irregularity_m", (4, 2, 2)),
    ("rail_offset", (4, 4)),
    ("rail_rate", (4, 4)),
    # VERSION 2 (2026-12-18): the tread point's contact angle and the flange point (profile contact)
    ("contact_angle_rad", (4, 2)),
    ("flange_normal_force_N", (4, 2)),
    ("flange_lateral_force_N", (4, 2)),
    ("flange_contact_angle_rad", (4, 2)),
    ("flange_in_contact", (4, 2)),
]
if list(ARRAY_FIELDS.items()) != _REPLY_FIELDS:
    raise ImportError(
        "ContactResult.ARRAY_FIELDS no longer matches the protocol's contact reply layout: "
        "update track_service/transport/protocol.py and docs/protocol.md and bump VERSION"
    )
REPLY_LAYOUT = _layout(_REPLY_FIELDS)
if set(BOOL_FIELDS) != {"in_contact"}:
    raise ImportError("the contact reply decoder knows one bool field, in_contact")
_IN_CONTACT = FIELD_SLICES["in_contact"]  # the reply body is ContactResult's buffer (FIELD_SLICES)
IRREGULARITY_LAYOUT = _layout([("irregularity_m", ARRAY_FIELDS["irregularity_m"])])
# the orchestrator's live vehicle state: 25 displacements, 25 velocities, 25 accelerations
VEHICLE_STATE_LAYOUT = _layout([("displacement", (25,)), ("velocity", (25,)), ("acceleration", (25,))])


def _body_size(layout: tuple[FieldLayout, ...]) -> int:
    return sum(f.size for f in layout)


FIXED_BODY_SIZE: dict[Kind, int] = {
    Kind.CONTACT_REQUEST: _body_size(REQUEST_LAYOUT),  # 256
    Kind.CONTACT_REPLY: _body_size(REPLY_LAYOUT),  # 2560
    Kind.IRREGULARITY: _body_size(IRREGULARITY_LAYOUT),  # 128
    Kind.VEHICLE_STATE: _body_size(VEHICLE_STATE_LAYOUT),  # 600
}
# Limits of the protocol (docs/service-limits.md says why each is what it is).
# The largest configure a schema-valid payload needs is ~40 KiB (every list at its maxItems,
# every number in its longest repr: tests/test_service_limits.py builds it); 64 KiB is the bound.
MAX_JSON_BODY = 64 * 1024
MAX_JSON_DEPTH = 16  # the schema's deepest payload nests 5 deep (track.stochastic[i].components)
MAX_ERROR_TEXT = 4096
# A communication step is at most 0.1 s (the scenario schema's communication_step_s maximum):
# a longer one would make the service tabulate the track over the distance travelled in it.
MAX_STEP_NS = 100_000_000
ERROR_CODE = struct.Struct("<I")
# The largest message the protocol ever sends: a configure request of MAX_JSON_BODY (a contact
# reply is 48 + 8 × BUFFER_SIZE = 2608 B, an error reply at most 48 + 4 + MAX_ERROR_TEXT).
LARGEST_MESSAGE = HEADER_SIZE + MAX_JSON_BODY


class Header(NamedTuple):
    kind: Kind
    run_digest: int
    step: int
    time_ns: int
    end_time_ns: int
    seq: int
    body_size: int


@lru_cache(maxsize=1024)
def run_digest(run_id: str) -> int:
    """64-bit BLAKE2b digest of the run id: lets a receiver check a message is for its run."""
    return int.from_bytes(hashlib.blake2b(run_id.encode(), digest_size=8).digest(), "little")


def ns_to_s(time_ns: int) -> float:
    """The one ns -> s conversion, the orchestrator's (`ns * 1e-9`), so direct == remote bitwise."""
    return time_ns * 1e-9


def _pack_header(
    buf: bytearray,
    kind: Kind,
    run_id: str,
    step: int,
    time_ns: int,
    end_time_ns: int,
    seq: int,
    body_size: int,
) -> None:
    try:
        HEADER.pack_into(
            buf,
            0,
            MAGIC,
            VERSION,
            kind,
            run_digest(run_id),
            step,
            time_ns,
            end_time_ns,
            seq,
            body_size,
        )
    except struct.error as exc:  # a step, time or seq outside its integer range
        raise BadValueError(f"header value out of range: {exc}") from None


def decode_header(data: bytes | bytearray | memoryview, *kinds: Kind) -> Header:
    """Check magic, version, kind (one of `kinds` if given) and size; return the header."""
    if len(data) < HEADER_SIZE:
        raise BadSizeError(f"message of {len(data)} B is shorter than the {HEADER_SIZE}-B header")
    magic, version, kind, digest, step, time_ns, end_ns, seq, body_size = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BadMagicError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise BadVersionError(f"protocol version {version}, this side speaks only {VERSION}")
    try:
        kind = Kind(kind)
    except ValueError:
        raise BadKindError(f"unknown message kind {kind}") from None
    if kinds and kind not in kinds:
        expected = " or ".join(k.name for k in kinds)
        raise BadKindError(f"message kind {kind.name}, expected {expected}")
    if body_size != len(data) - HEADER_SIZE:
        raise BadSizeError(
            f"{kind.name}: header says body of {body_size} B, message carries {len(data) - HEADER_SIZE} B"
        )
    fixed = FIXED_BODY_SIZE.get(kind)
    if fixed is not None and body_size != fixed:
        raise BadSizeError(f"{kind.name}: body of {body_size} B, expected {fixed} B")
    if kind in (Kind.CONFIGURE_REQUEST, Kind.CONFIGURE_REPLY) and body_size > MAX_JSON_BODY:
        raise BadSizeError(f"{kind.name}: body of {body_size} B exceeds {MAX_JSON_BODY} B")
    return Header(kind, digest, step, time_ns, end_ns, seq, body_size)


def check_run(header: Header, run_id: str) -> None:
    if header.run_digest != run_digest(run_id):
        raise RunIdMismatchError(
            f"{header.kind.name} carries run digest {header.run_digest:#018x}, "
            f"which is not run {run_id!r} ({run_digest(run_id):#018x})"
        )


def _check_times(header: Header) -> None:
    # end == time is allowed: the initial query asks for the rail at t_0 itself (H = 0).
    if header.end_time_ns < header.time_ns:
        raise BadValueError(
            f"{header.kind.name}: end_time_ns {header.end_time_ns} is before time_ns {header.time_ns}"
        )


def check_step_length(time_ns: int, end_time_ns: int) -> None:
    """A contact request's step H = end − time is at most MAX_STEP_NS."""
    if end_time_ns - time_ns > MAX_STEP_NS:
        raise BadValueError(
            f"step of {end_time_ns - time_ns} ns exceeds the limit MAX_STEP_NS = {MAX_STEP_NS} ns (0.1 s)"
        )


def json_depth(obj: Any) -> int:
    """Nesting depth of a parsed JSON value (a scalar 0, {} or [] 1), without recursion."""
    depth, stack = 0, [(obj, 1)]
    while stack:
        value, level = stack.pop()
        if isinstance(value, dict):
            children: Any = value.values()
        elif isinstance(value, list):
            children = value
        else:
            continue
        depth = max(depth, level)
        if level > MAX_JSON_DEPTH:  # deep enough to refuse: stop walking
            return level
        stack.extend((child, level + 1) for child in children)
    return depth


def _slices(layout: tuple[FieldLayout, ...]) -> tuple[tuple[str, slice, tuple[int, ...]], ...]:
    """(name, slice of the float64 body array, shape) per field; precomputed: it is per step."""
    return tuple(
        (f.name, slice((f.offset - HEADER_SIZE) // 8, (f.offset - HEADER_SIZE + f.size) // 8), f.shape)
        for f in layout
    )


_REQUEST_SLICES = _slices(REQUEST_LAYOUT)
_REPLY_SLICES = _slices(REPLY_LAYOUT)
_IRREGULARITY_SLICES = _slices(IRREGULARITY_LAYOUT)


def _zero_or_one(values: np.ndarray) -> bool:
    return bool(((values == 0) | (values == 1)).all())  # np.isin is ten times slower


def _check_finite(
    values: np.ndarray, slices: tuple[tuple[str, slice, tuple[int, ...]], ...], what: str
) -> None:
    if np.isfinite(values).all():
        return
    for name, sl, _ in slices:
        if not np.isfinite(values[sl]).all():
            raise NonFiniteError(f"{what}: field {name!r} has non-finite values")
    raise NonFiniteError(f"{what}: non-finite values")  # unreachable unless layout is wrong


# ---------------------------------------------------------------- configure (JSON bodies)


# Configuration may hold ±infinity (e.g. a conical tread's transverse radius), which Python's
# JSON writes as Infinity; NaN is never a meaningful parameter and is refused both ways.
def _parse_constant(name: str) -> float:
    if name == "NaN":
        raise NonFiniteError("JSON body contains NaN")
    return float(name.replace("Infinity", "inf"))


def _find_nan(obj: Any, path: str) -> str | None:
    if isinstance(obj, float) and math.isnan(obj):
        return path
    if isinstance(obj, Mapping):
        items = ((f"{path}.{k}" if path else str(k), v) for k, v in obj.items())
    elif isinstance(obj, list | tuple):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(obj))
    else:
        return None
    return next((found for key, v in items if (found := _find_nan(v, key)) is not None), None)


def _encode_json(kind: Kind, run_id: str, obj: Mapping[str, Any]) -> bytes:
    nan_at = _find_nan(obj, "")
    if nan_at is not None:
        raise NonFiniteError(f"{kind.name}: {nan_at} is NaN")
    try:
        body = json.dumps(dict(obj), separators=(",", ":")).encode()
    except (TypeError, ValueError) as exc:
        raise BadValueError(f"{kind.name}: not JSON-serialisable: {exc}") from None
    buf = bytearray(HEADER_SIZE + len(body))
    _pack_header(buf, kind, run_id, 0, 0, 0, 0, len(body))
    buf[HEADER_SIZE:] = body
    return bytes(buf)


def _decode_json(data: bytes, kind: Kind, run_id: str) -> tuple[Header, dict[str, Any]]:
    header = decode_header(data, kind)
    check_run(header, run_id)
    try:
        obj = json.loads(bytes(data[HEADER_SIZE:]).decode("utf-8"), parse_constant=_parse_constant)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadValueError(f"{kind.name}: body is not UTF-8 JSON: {exc}") from None
    except RecursionError:  # the C parser's own bound, far deeper than MAX_JSON_DEPTH
        raise BadValueError(f"{kind.name}: JSON nested deeper than {MAX_JSON_DEPTH} levels") from None
    if not isinstance(obj, dict):
        raise BadValueError(f"{kind.name}: body is JSON {type(obj).__name__}, expected an object")
    if json_depth(obj) > MAX_JSON_DEPTH:
        raise BadValueError(f"{kind.name}: JSON nested deeper than {MAX_JSON_DEPTH} levels")
    return header, obj


def encode_configure_request(run_id: str, config: Mapping[str, Any]) -> bytes:
    return _encode_json(Kind.CONFIGURE_REQUEST, run_id, config)


def decode_configure_request(data: bytes, run_id: str) -> dict[str, Any]:
    return _decode_json(data, Kind.CONFIGURE_REQUEST, run_id)[1]


def encode_configure_reply(run_id: str, info: Mapping[str, Any]) -> bytes:
    return _encode_json(Kind.CONFIGURE_REPLY, run_id, info)


def decode_configure_reply(data: bytes, run_id: str) -> dict[str, Any]:
    return _decode_json(data, Kind.CONFIGURE_REPLY, run_id)[1]


# ---------------------------------------------------------------- contact request


class ContactRequest(NamedTuple):
    header: Header
    displacement: np.ndarray  # (4, 4) [wheelset, (z, y, roll, yaw)] m, rad
    velocity: np.ndarray  # (4, 4) m/s, rad/s


class ContactRequestEncoder:
    """Serialises contact requests into one preallocated buffer (valid until the next call)."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self._buf = bytearray(HEADER_SIZE + FIXED_BODY_SIZE[Kind.CONTACT_REQUEST])
        self._values = np.frombuffer(self._buf, dtype=F64, offset=HEADER_SIZE)
        self._disp = self._values[:16].reshape(4, 4)
        self._vel = self._values[16:].reshape(4, 4)

    def encode(
        self,
        step: int,
        time_ns: int,
        end_time_ns: int,
        seq: int,
        displacement: np.ndarray,
        velocity: np.ndarray,
    ) -> bytearray:
        for name, arr in (("displacement", displacement), ("velocity", velocity)):
            if np.shape(arr) != (4, 4):
                raise BadSizeError(f"{name} has shape {np.shape(arr)}, expected (4, 4)")
        if end_time_ns < time_ns:
            raise BadValueError(f"end_time_ns {end_time_ns} is before time_ns {time_ns}")
        check_step_length(time_ns, end_time_ns)
        self._disp[...] = displacement
        self._vel[...] = velocity
        _check_finite(self._values, _REQUEST_SLICES, "contact request")
        _pack_header(
            self._buf,
            Kind.CONTACT_REQUEST,
            self.run_id,
            step,
            time_ns,
            end_time_ns,
            seq,
            FIXED_BODY_SIZE[Kind.CONTACT_REQUEST],
        )
        return self._buf


def decode_contact_request(data: bytes, run_id: str) -> ContactRequest:
    header = decode_header(data, Kind.CONTACT_REQUEST)
    check_run(header, run_id)
    _check_times(header)
    check_step_length(header.time_ns, header.end_time_ns)
    values = np.frombuffer(data, dtype=F64, offset=HEADER_SIZE).copy()
    _check_finite(values, _REQUEST_SLICES, "contact request")
    return ContactRequest(header, values[:16].reshape(4, 4), values[16:].reshape(4, 4))


_REQUEST_BODY = FIXED_BODY_SIZE[Kind.CONTACT_REQUEST]
_REPLY_BODY = FIXED_BODY_SIZE[Kind.CONTACT_REPLY]


class ContactRequestReader:
    """`decode_contact_request`'s common case in a handful of operations: the service's per-step path.

    `read(data)` returns (step, time_ns, end_time_ns, seq, displacement, velocity), the arrays
    read-only (4, 4) views of `data`, for a well-formed request of this run with finite values, and
    None for anything else; decode_contact_request, which checks everything and says what is wrong,
    then decides. It accepts nothing that decode_contact_request refuses (tests/test_protocol.py).
    """

    def __init__(self, run_id: str) -> None:
        self._prefix = _PREFIX.pack(MAGIC, VERSION, Kind.CONTACT_REQUEST, run_digest(run_id))

    def read(self, data: bytes) -> tuple[int, int, int, int, np.ndarray, np.ndarray] | None:
        if len(data) != HEADER_SIZE + _REQUEST_BODY or not data.startswith(self._prefix):
            return None
        step, time_ns, end_ns, seq, body_size = _REST.unpack_from(data, _PREFIX.size)
        values = np.frombuffer(data, F64, offset=HEADER_SIZE)
        if (
            body_size != _REQUEST_BODY
            or not 0 <= end_ns - time_ns <= MAX_STEP_NS
            or not np.isfinite(values).all()
        ):
            return None
        return step, time_ns, end_ns, seq, values[:16].reshape(4, 4), values[16:].reshape(4, 4)


# ---------------------------------------------------------------- contact reply


class ContactReplyEncoder:
    """Serialises ContactResults into one preallocated buffer (valid until the next call)."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self._buf = bytearray(HEADER_SIZE + FIXED_BODY_SIZE[Kind.CONTACT_REPLY])
        self._values = np.frombuffer(self._buf, dtype=F64, offset=HEADER_SIZE)

    @property
    def body(self) -> np.ndarray:
        """The message body (BUFFER_SIZE float64, ContactResult's buffer layout) to write into
        before `seal`: e.g. by the contact kernel, which then produces the reply without a copy."""
        return self._values

    def seal(self, step: int, time_ns: int, end_time_ns: int, seq: int) -> bytearray:
        """The reply whose body the caller wrote into `body` (0/1 contact flags): checked, headed."""
        _check_finite(self._values, _REPLY_SLICES, "contact reply")
        _pack_header(
            self._buf,
            Kind.CONTACT_REPLY,
            self.run_id,
            step,
            time_ns,
            end_time_ns,
            seq,
            FIXED_BODY_SIZE[Kind.CONTACT_REPLY],
        )
        return self._buf

    def encode(self, result: ContactResult, time_ns: int, end_time_ns: int, seq: int) -> bytearray:
        try:
            self._values[...] = result.buffer()  # the body's layout: one copy
        except ValueError as exc:
            raise BadValueError(f"contact reply: {exc}") from None
        _check_finite(self._values, _REPLY_SLICES, "contact reply")
        _pack_header(
            self._buf,
            Kind.CONTACT_REPLY,
            self.run_id,
            result.step,
            time_ns,
            end_time_ns,
            seq,
            FIXED_BODY_SIZE[Kind.CONTACT_REPLY],
        )
        return self._buf


def decode_contact_reply(data: bytes, run_id: str) -> tuple[Header, ContactResult]:
    header = decode_header(data, Kind.CONTACT_REPLY)
    check_run(header, run_id)
    _check_times(header)
    values = np.frombuffer(data, dtype=F64, offset=HEADER_SIZE).astype(np.float64)  # a native copy
    _check_finite(values, _REPLY_SLICES, "contact reply")
    flags = values[_IN_CONTACT].reshape(ARRAY_FIELDS["in_contact"])
    if not _zero_or_one(flags):
        raise BadValueError("contact reply: in_contact holds values other than 0/1")
    # the body is ContactResult's buffer layout (checked at import): views, every shape by construction
    result = ContactResult.from_buffer(
        header.step, ns_to_s(header.time_ns), ns_to_s(header.end_time_ns), values, flags != 0.0
    )
    return header, result


class ContactReplyReader:
    """`decode_contact_reply`'s common case for the reply awaited: the orchestrator's per-step path.

    `read_values(data, step, time_ns, end_time_ns, seq)` returns the reply's ContactValues when
    `data` is exactly the contact reply of this run to that request (the whole header is known in
    advance, so one comparison checks it) with finite values and 0/1 contact flags, and None for
    anything else; decode_contact_reply (or decode_error), which says what is wrong, then decides.
    It accepts nothing that decode_contact_reply refuses (tests/test_protocol.py). The read is
    the orchestrator's compiled `railcosim_read_reply` (orchestrator/cosim/master_kernels.c, ~5 µs a
    reply less than numpy's; docs/protocol.md, 2026-12-18): only the orchestrator reads replies,
    and it needs those kernels anyway (orchestrator.cosim.native.KernelBuildError if they cannot be
    built).
    """

    def __init__(self, run_id: str) -> None:
        from orchestrator.cosim import native  # the orchestrator's side only: the service never loads it

        self._digest = run_digest(run_id)
        self._read, self._pointer = native.function("railcosim_read_reply"), native.pointer

    def expected_header(self, step: int, time_ns: int, end_time_ns: int, seq: int) -> bytes | None:
        """The header the reply to that request has, or None if no reply can have it."""
        try:
            return HEADER.pack(
                MAGIC, VERSION, Kind.CONTACT_REPLY, self._digest, step, time_ns, end_time_ns, seq, _REPLY_BODY
            )
        except struct.error:
            return None

    def read_values(
        self, data: bytes, step: int, time_ns: int, end_time_ns: int, seq: int
    ) -> ContactValues | None:
        header = self.expected_header(step, time_ns, end_time_ns, seq)
        if header is None:
            return None
        values = np.empty(_REPLY_BODY // 8)
        in_contact = np.empty(ARRAY_FIELDS["in_contact"], dtype=np.bool_)
        if not self._read(
            data,
            len(data),
            header,
            HEADER_SIZE,
            values.size,
            _IN_CONTACT.start,
            _IN_CONTACT.stop - _IN_CONTACT.start,
            self._pointer(values),
            self._pointer(in_contact),
        ):
            return None
        return ContactValues(step, ns_to_s(time_ns), ns_to_s(end_time_ns), values, in_contact)


# ---------------------------------------------------------------- irregularity (published)


class Irregularity(NamedTuple):
    header: Header
    irregularity_m: np.ndarray  # (4, 2, 2) [wheelset, side, (vertical, lateral)] m


class IrregularityEncoder:
    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self._buf = bytearray(HEADER_SIZE + FIXED_BODY_SIZE[Kind.IRREGULARITY])
        self._values = np.frombuffer(self._buf, dtype=F64, offset=HEADER_SIZE)

    def encode(self, step: int, time_ns: int, end_time_ns: int, irregularity_m: np.ndarray) -> bytearray:
        shape = IRREGULARITY_LAYOUT[0].shape
        if np.shape(irregularity_m) != shape:
            raise BadSizeError(f"irregularity has shape {np.shape(irregularity_m)}, expected {shape}")
        self._values[...] = np.ravel(irregularity_m)
        _check_finite(self._values, _IRREGULARITY_SLICES, "irregularity")
        _pack_header(
            self._buf,
            Kind.IRREGULARITY,
            self.run_id,
            step,
            time_ns,
            end_time_ns,
            0,
            FIXED_BODY_SIZE[Kind.IRREGULARITY],
        )
        return self._buf


def decode_irregularity(data: bytes, run_id: str) -> Irregularity:
    header = decode_header(data, Kind.IRREGULARITY)
    check_run(header, run_id)
    _check_times(header)
    values = np.frombuffer(data, dtype=F64, offset=HEADER_SIZE).copy()
    _check_finite(values, _IRREGULARITY_SLICES, "irregularity")
    return Irregularity(header, values.reshape(IRREGULARITY_LAYOUT[0].shape))


# ---------------------------------------------------------------- vehicle state (live)


class VehicleState(NamedTuple):
    header: Header
    displacement: np.ndarray  # (25,) DOF order of DESIGN.md, m / rad
    velocity: np.ndarray
    acceleration: np.ndarray


_VEHICLE_STATE_SLICES = _slices(VEHICLE_STATE_LAYOUT)


class VehicleStateEncoder:
    """The orchestrator's per-step vehicle state for live subscribers (…/vehicle/state)."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self._buf = bytearray(HEADER_SIZE + FIXED_BODY_SIZE[Kind.VEHICLE_STATE])
        self._values = np.frombuffer(self._buf, dtype=F64, offset=HEADER_SIZE)

    def encode(self, step: int, time_ns: int, outputs: np.ndarray) -> bytearray:
        """`outputs`: the FMU's outputs (displacements, velocities, accelerations), as
        VEHICLE_STATE_LAYOUT lays them out."""
        if np.shape(outputs) != self._values.shape:
            raise BadSizeError(f"vehicle state has shape {np.shape(outputs)}, expected {self._values.shape}")
        self._values[...] = outputs
        _check_finite(self._values, _VEHICLE_STATE_SLICES, "vehicle state")
        _pack_header(
            self._buf,
            Kind.VEHICLE_STATE,
            self.run_id,
            step,
            time_ns,
            time_ns,
            0,
            FIXED_BODY_SIZE[Kind.VEHICLE_STATE],
        )
        return self._buf


def decode_vehicle_state(data: bytes, run_id: str) -> VehicleState:
    header = decode_header(data, Kind.VEHICLE_STATE)
    check_run(header, run_id)
    values = np.frombuffer(data, dtype=F64, offset=HEADER_SIZE).copy()
    _check_finite(values, _VEHICLE_STATE_SLICES, "vehicle state")
    return VehicleState(header, values[:25], values[25:50], values[50:])


# ---------------------------------------------------------------- error reply


class ErrorReply(NamedTuple):
    header: Header
    code: ErrorCode
    message: str


def encode_error(
    run_id: str,
    code: ErrorCode,
    message: str,
    step: int = 0,
    time_ns: int = 0,
    end_time_ns: int = 0,
    seq: int = 0,
) -> bytes:
    """Error reply; step, times and seq echo the request when its header could be read."""
    text = message.encode("utf-8", "replace")[:MAX_ERROR_TEXT]
    buf = bytearray(HEADER_SIZE + ERROR_CODE.size + len(text))
    _pack_header(buf, Kind.ERROR_REPLY, run_id, step, time_ns, end_time_ns, seq, len(buf) - HEADER_SIZE)
    ERROR_CODE.pack_into(buf, HEADER_SIZE, code)
    buf[HEADER_SIZE + ERROR_CODE.size :] = text
    return bytes(buf)


def decode_error(data: bytes, run_id: str) -> ErrorReply:
    header = decode_header(data, Kind.ERROR_REPLY)
    check_run(header, run_id)
    if header.body_size < ERROR_CODE.size:
        raise BadSizeError(f"ERROR_REPLY: body of {header.body_size} B has no error code")
    (raw,) = ERROR_CODE.unpack_from(data, HEADER_SIZE)
    try:
        code = ErrorCode(raw)
    except ValueError:
        raise BadValueError(f"ERROR_REPLY: unknown error code {raw}") from None
    try:
        message = bytes(data[HEADER_SIZE + ERROR_CODE.size :]).decode("utf-8")
    except UnicodeDecodeError:
        raise BadValueError("ERROR_REPLY: message is not UTF-8") from None
    return ErrorReply(header, code, message)
