"""The timeseries writer's text: orjson's serialisation with repr's notation put back where the two
differ is byte for byte the repr of every float (what the recorder itself writes after the writer
died, and what the writer writes without orjson)."""

import struct
import subprocess
import sys

import numpy as np
import pytest

from orchestrator.runtime.recorder import _WRITER_SOURCE, _csv_lines

# repr's notation changes at 1e-4 and 1e16; the extremes of the doubles, signed zeros, non-finite
EDGES = [
    0.0,
    -0.0,
    1e-4,
    -1e-4,
    9.999999999999999e-05,
    1e16,
    9999999999999998.0,
    1e15,
    123456789012345.6,
    5e-324,
    2.2250738585072014e-308,
    1.7976931348623157e308,
    float("inf"),
    float("-inf"),
    float("nan"),
    0.1,
    2.0**53,
    -(2.0**63),
]


def rows() -> np.ndarray:
    """Random bit patterns (every exponent, NaNs, subnormals), decimals over every magnitude, the edges."""
    rng = np.random.default_rng(7)
    bits = rng.integers(0, 2**64, size=40_000, dtype=np.uint64).view(np.float64)
    scaled = np.concatenate([rng.standard_normal(200) * 10.0**e for e in range(-320, 308, 4)])
    rounded = np.round(rng.standard_normal(20_000) * 1000.0, 3)
    values = np.concatenate([bits, scaled, rounded, EDGES * 10])
    cols = 36
    return values[: len(values) // cols * cols].reshape(-1, cols)


def written(tmp_path, data: np.ndarray, without_orjson: bool) -> bytes:
    out = tmp_path / ("slow.csv" if without_orjson else "fast.csv")
    out.write_bytes(b"")
    chunks = b"".join(
        struct.pack("<II", *c.shape) + np.ascontiguousarray(c, dtype="<f8").tobytes()
        for c in np.array_split(data, 7)
    )
    prelude = "import sys; sys.modules['orjson'] = None\n" if without_orjson else ""
    subprocess.run([sys.executable, "-c", prelude + _WRITER_SOURCE, str(out)], input=chunks, check=True)
    return out.read_bytes()


@pytest.mark.parametrize("without_orjson", [False, True], ids=["orjson", "stdlib"])
def test_writer_text_is_the_repr_of_every_float(tmp_path, without_orjson):
    data = rows()
    text = written(tmp_path, data, without_orjson)
    assert text == _csv_lines(data)
    assert text.count(b"\n") == data.shape[0]
