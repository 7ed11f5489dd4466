"""The CSV rows formatted in C (report/csv_rows.c) are Python's "%.10g", byte for byte."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import build
from ssmr_codegen.report import outputs
from ssmr_codegen.simulate import main

COLS = 7


def python_rows(rows: np.ndarray) -> bytes:
    line = ",".join([outputs.CSV_VALUE_FORMAT] * rows.shape[1]) + "\n"
    return ((line * rows.shape[0]) % tuple(rows.ravel().tolist())).encode("ascii")


def assert_same_as_python(values: np.ndarray) -> None:
    values = np.asarray(values, dtype=np.float64).ravel()
    values = np.concatenate([values, np.zeros(-values.size % COLS)])
    rows = values.reshape(-1, COLS)
    fmt = outputs.CsvRows(build.load(), 2048, COLS)
    for i in range(0, rows.shape[0], 2048):
        part = rows[i : i + 2048]
        got, want = bytes(fmt(part)), python_rows(part)
        if got != want:
            bad = [
                (float(v), a, b)
                for line_a, line_b, row in zip(
                    got.decode().splitlines(), want.decode().splitlines(), part, strict=True
                )
                for a, b, v in zip(line_a.split(","), line_b.split(","), row, strict=True)
                if a != b
            ]
            raise AssertionError(f"C and Python differ (value, C, Python): {bad[:5]}")


def near_ties(rng: np.random.Generator, n: int) -> np.ndarray:
    """Doubles nearest to ten significant digits followed by a 5, and their neighbours."""
    mantissa = rng.integers(10**9, 10**10, n)
    exponent = rng.integers(-45, 60, n)
    x = np.array([float(f"{m}5e{e}") for m, e in zip(mantissa, exponent, strict=True)])
    return np.concatenate([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf), -x])


def test_random_bit_patterns() -> None:
    # every exponent: subnormals, huge values, NaNs with either sign, infinities
    bits = np.random.default_rng(1).integers(0, 2**64, 300_000, dtype=np.uint64)
    assert_same_as_python(bits.view(np.float64))


def test_magnitudes_of_the_fast_path_and_beyond() -> None:
    rng = np.random.default_rng(2)
    x = np.exp(rng.uniform(np.log(1e-45), np.log(1e65), 300_000))
    assert_same_as_python(x * rng.choice([-1.0, 1.0], x.size))


def test_values_next_to_rounding_ties() -> None:
    assert_same_as_python(near_ties(np.random.default_rng(3), 30_000))


def test_exact_ties_round_half_to_even() -> None:
    rng = np.random.default_rng(4)
    # 11-digit integers ending in 5, and the same scaled by powers of two (still exact)
    ties = (rng.integers(10**9, 10**10, 20_000) * 10 + 5).astype(np.float64)
    assert_same_as_python(np.concatenate([ties * 2.0**-k for k in range(0, 40, 3)]))
    assert_same_as_python(np.array([0.5, 1.5, 2.5, 9999999999.5, 1234567890.5, 12345678905.0]))


def test_powers_of_ten_and_the_switch_points() -> None:
    p = np.array([float(f"1e{k}") for k in range(-323, 309)])
    edges = [
        float(f"{m}e{k}")
        for m in ("9.9999999995", "9.99999999949999", "9.99999999950001", "1.0000000005")
        for k in range(-330, 310)
    ]
    x = np.concatenate([p, np.array(edges)])
    assert_same_as_python(np.concatenate([x, np.nextafter(x, 0), np.nextafter(x, np.inf), -x]))


def test_special_values() -> None:
    specials = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 5e-324, -5e-324, 1e-5, 1e16,
                2.2250738585072014e-308, 1.7976931348623157e308, 9.99999999995e-6, 1e-4,
                0.00009999999999949999, 123456789.0, 1234567890.0, 0.1, 1 / 3]  # fmt: skip
    assert_same_as_python(np.array(specials))
    fmt = outputs.CsvRows(build.load(), 1, 3)
    assert bytes(fmt(np.array([[np.nan, -np.nan, -0.0]]))) == b"nan,nan,-0\n"


def test_series_like_values() -> None:
    rng = np.random.default_rng(5)
    walk = rng.normal(size=200_000).cumsum() * 1e-3
    assert_same_as_python(np.concatenate([walk, np.round(walk, 3), np.arange(50_001) * 1e-3]))


def test_rows_of_the_wrong_shape_are_refused() -> None:
    fmt = outputs.CsvRows(build.load(), 4, 3)
    with pytest.raises(ValueError, match="rows must be"):
        fmt(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="rows must be"):
        fmt(np.zeros((2, 4)))


def test_written_csv_is_python_formatting_of_the_series(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["--out", str(out), "--no-plots", "--set", "simulation.T=3"]) == 0
    series = outputs.load_timeseries(out / outputs.SERIES_HDF5)
    rows = np.column_stack(list(series.values()))
    want = (",".join(series) + "\n").encode("ascii") + python_rows(rows)
    assert (out / outputs.SERIES_CSV).read_bytes() == want
