"""The batched recording engine gives exactly what the step-by-step definitions give.

Batches of steps (the recorder process takes up to 64 at once) go through IndexCalculator.step_batch,
VehicleFrames.update_batch, one orjson call and one fill (mcap_format), each in C where
recording_kernels.c is built (orchestrator.native) and in Python else; every test here compares
bits or bytes with the step-by-step code or with orjson on the dict, for both.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from orchestrator import native
from orchestrator.indices import IndexCalculator
from orchestrator.mcap_format import BatchFormatter
from orchestrator.recording import Recorder
from orchestrator.recording_bench import STATIC_WHEEL_LOAD_N, synthetic_step
from orchestrator.scene import VehicleFrames

DT = 0.01


def steps(n: int, unloaded_first: int = 0) -> list[tuple[np.ndarray, Any]]:
    out = []
    for k in range(n):
        outputs, contact = synthetic_step(k, DT)
        if k < unloaded_first:
            contact.normal_force_N[1, 0] = 0.0  # not every wheel loaded yet
        if k % 17 == 5:
            outputs[52] = np.nan
            contact.lateral_force_N[2, 1] = -np.inf
        if k % 23 == 3:
            contact.normal_force_N[0, 1] = -0.0
        out.append((outputs, contact))
    return out


def bits(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


CALCULATORS = {
    "default": lambda: IndexCalculator(DT, 20.0),
    "static-load-settle": lambda: IndexCalculator(DT, 20.0, np.full((4, 2), STATIC_WHEEL_LOAD_N),
                                                  settle_time_s=0.37),
    "short-windows": lambda: IndexCalculator(DT, 16.4, nadal_window_m=0.5, prudhomme_window_m=0.3,
                                             sperling_window_s=0.12, sperling_update_s=0.05,
                                             include_gravity_tilt=True, settle_time_s=0.2),
    "update-longer-than-window": lambda: IndexCalculator(DT, 20.0, sperling_window_s=0.08,
                                                         sperling_update_s=0.3),
}


def kernels(use: str) -> Any:
    if use == "python":
        return native.python_only()
    if native.library() is None:
        pytest.skip(native.status())
    return contextlib.nullcontext()


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # inf - inf in the means
@pytest.mark.parametrize("use", ["native", "python"])
@pytest.mark.parametrize("name", CALCULATORS)
@pytest.mark.parametrize("batch", [1, 5, 64, 130])
def test_index_batches_are_bit_for_bit_the_steps(name: str, batch: int, use: str) -> None:
    data = steps(400, unloaded_first=7)
    one, many = CALCULATORS[name](), CALCULATORS[name]()
    expected = []
    for outputs, contact in data:
        one.step(outputs, contact)
        expected.append(one.values.copy())
    got = []
    with kernels(use):
        for start in range(0, len(data), batch):
            part = data[start:start + batch]
            out = np.empty((len(part), len(many.values)))
            many.step_batch(np.array([o for o, _ in part]),
                            np.array([c.normal_force_N for _, c in part]),
                            np.array([c.lateral_force_N for _, c in part]),
                            np.array([c.generalized_force for _, c in part]), out)
            got.extend(out)
    np.testing.assert_array_equal(bits(got), bits(expected))
    np.testing.assert_array_equal(bits(many.values), bits(one.values))
    assert many.summary() == one.summary()
    # and both go on alike
    outputs, contact = data[-1]
    one.step(outputs, contact)
    many.step(outputs, contact)
    np.testing.assert_array_equal(bits(many.values), bits(one.values))


@pytest.mark.parametrize("use", ["native", "python"])
@pytest.mark.parametrize("scale", [1.0, 40.0])
def test_frame_batches_are_bit_for_bit_the_steps(scale: float, use: str) -> None:
    data = steps(100)
    frames = VehicleFrames((8.8, 6.2, -6.2, -8.8), motion_scale=scale)
    rng = np.random.default_rng(5)
    outputs = np.array([o for o, _ in data]) * 10.0 ** rng.integers(-3, 6, (100, 75))  # large too
    positions = np.arange(100) * 0.2 + 1e-3
    out = np.empty((100, 49))
    with kernels(use):
        frames.update_batch(outputs, positions, out)
    expected = []
    for o, x in zip(outputs, positions, strict=True):
        frames.update(o, float(x))
        expected.append(list(frames.values))
    np.testing.assert_array_equal(bits(out), bits(expected))


ODD_COSIM: list[dict[str, Any]] = [
    {"a_us": 1.5, "n": 1, "r": 1e-9, "i": np.int64(-3)},
    {"a_us": np.float64(0.1), "n": True, "r": -0.0, "i": 7},           # a bool
    {"a_us": np.float32(0.1), "n": 2, "r": float("nan"), "i": 8},     # float32, NaN
    {"a_us": 2.0, "n": 2**63 + 5, "r": float("inf"), "i": 9},         # beyond int64
    {"n": 1, "a_us": 2.0, "r": 0.5, "i": 3},                          # another key order
    {"a_us": 1e300, "n": -(2**63), "r": 5e-324, "i": np.int32(4)},    # an int32
]


def test_cosim_messages_are_what_orjson_makes_of_the_dict(tmp_path: Path) -> None:
    for kwargs in ({}, {"background": False}):
        path = tmp_path / f"c{len(kwargs)}.mcap"
        calc = IndexCalculator(DT, 20.0)
        rec = Recorder(path, scenario={}, modal={}, versions={}, index_calculator=calc, **kwargs)
        expected = []
        for k in range(60):
            outputs, contact = synthetic_step(k, DT)
            cosim = ODD_COSIM[k % len(ODD_COSIM)] if k % 3 else ODD_COSIM[0]
            step = np.int64(k) if k % 5 == 4 else k
            time_ns = k * 10_000_000
            rec.record_step(step, time_ns, outputs, contact, cosim)
            expected.append(orjson.dumps({"step": step, "time": time_ns * 1e-9, **cosim},
                                         option=orjson.OPT_SERIALIZE_NUMPY))
        rec.close()
        with open(path, "rb") as f:
            got = [m.data for _, c, m in make_reader(f).iter_messages(log_time_order=False)
                   if c.topic == "/cosim/step"]
        assert got == expected


def record_odd_run(path: Path, **kwargs: Any) -> None:
    """Steps whose numbers and /cosim/step values take every path of the formatters."""
    rng = np.random.default_rng(7)
    rec = Recorder(path, scenario={}, modal={}, versions={}, chunk_size=200_000,
                   index_calculator=IndexCalculator(DT, 20.0), **kwargs)
    for k, (outputs, contact) in enumerate(steps(300, unloaded_first=3)):
        outputs = outputs * 10.0 ** rng.integers(-300, 300, 75)
        outputs[k % 75] = (np.nan, np.inf, -0.0, 5e-324)[k % 4]
        contact.in_contact[k % 4, k % 2] = bool(k % 3)
        cosim = ODD_COSIM[k % len(ODD_COSIM)] if k % 4 else ODD_COSIM[0]
        rec.record_step(k, k * 1_234_567_891 + 10**17, outputs, contact, cosim)
    rec.close()


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # inf and NaN in the steps
def test_native_and_python_formatters_write_the_same_file(tmp_path: Path) -> None:
    if native.fill_records() is None:
        pytest.skip(native.status())
    for kwargs in ({"background": False}, {"process": False}):
        record_odd_run(tmp_path / "native.mcap", **kwargs)
        with native.python_only():
            record_odd_run(tmp_path / "python.mcap", **kwargs)
        assert (tmp_path / "native.mcap").read_bytes() == (tmp_path / "python.mcap").read_bytes()
    with native.python_only():
        rec = Recorder(tmp_path / "p.mcap", scenario={}, modal={}, versions={}, background=False,
                       index_calculator=IndexCalculator(DT, 20.0))
        outputs, contact = synthetic_step(0, DT)
        rec.record_step(0, 0, outputs, contact, {"x_us": 1.0})
        assert isinstance(rec._engine._formatter, BatchFormatter)
        assert not rec._engine._formatter.native
        rec.close()


@pytest.mark.skipif(native.fast_crc() is None, reason="no PCLMULQDQ CRC here")
def test_fast_crc_is_zlibs_crc32() -> None:
    import zlib

    crc = native.fast_crc()
    assert crc is not None
    data = np.random.default_rng(3).integers(0, 256, 70_000, dtype=np.uint8).tobytes()
    for n in [*range(0, 200), 1023, 4096, 65_537, len(data)]:
        for start in (0, 1, 7):
            chunk = data[start:start + n]
            for value in (0, 0x12345678, 0xFFFFFFFF):
                assert crc.crc32(chunk, value) == zlib.crc32(chunk, value), (n, start, value)
    assert crc.crc32(bytearray(data[:999])) == zlib.crc32(data[:999])
