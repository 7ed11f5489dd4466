"""Hostile reference files (CSV tables, ROS 2 logs, paths, waypoints): one-line errors only.

Every case either loads or raises a ConfigError of one line that names the file; nothing
raises anything else. ``SSMR_FUZZ_EXAMPLES`` scales the number of cases, as in test_fuzz.py.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssmr_codegen.runtime import config
from ssmr_codegen.simulate import main as simulate_main

EXAMPLES = int(os.environ.get("SSMR_FUZZ_EXAMPLES", "40"))

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 50).map(str),
    st.sampled_from(
        [
            "",
            " ",
            "nan",
            "inf",
            "-inf",
            "1e400",
            "abc",
            "0x10",
            "1,2",
            '"3"',
            "\x00",
            "1e-320",
            "--1",
            "١",
        ]
    ),
    st.text(max_size=6),
)
headers = st.one_of(
    st.just("t,X,Y"),
    st.just("t,X,Y,theta"),
    st.permutations(["t", "X", "Y", "theta"]).map(",".join),
    st.lists(st.sampled_from(["t", "X", "Y", "theta", "x", "T", "", "y "]), max_size=5).map(
        ",".join
    ),
    st.text(max_size=10),
)


@st.composite
def tables(draw: st.DrawFn) -> bytes:
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=200))
    head = draw(headers)
    n = draw(st.integers(0, 14))
    good = draw(st.booleans())
    lines = [head]
    for k in range(n):
        if good:
            row = [f"{0.25 * k:g}", f"{0.1 * k:g}", f"{0.02 * k * k:g}", "0.1"]
            if draw(st.integers(0, 5)) == 0:
                row[draw(st.integers(0, 3))] = draw(cells)
        else:
            row = [draw(cells) for _ in range(draw(st.integers(0, 5)))]
        lines.append(",".join(row))
    return "\n".join(lines).encode("utf-8", "surrogatepass")


def _load(text: str, folder: Path, overrides: list[str] | None = None) -> None:
    cfg = folder / "s.toml"
    cfg.write_text(text, encoding="utf-8")
    try:
        config.load(str(cfg), overrides)
    except config.ConfigError as exc:
        assert "\n" not in str(exc) and "\r" not in str(exc)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(tables(), st.sampled_from(["0.5", "1.0", "3.0"]), st.sampled_from(["0", "0.01", "5"]))
def test_hostile_tables(body: bytes, T: str, smoothing: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "poses.csv").write_bytes(body)
        _load(
            f'base = "paper"\n[reference]\nkind = "table"\nfile = "poses.csv"\n'
            f"smoothing = {smoothing}\n[simulation]\nT = {T}\n",
            folder,
        )


files = st.sampled_from(
    [
        "",
        ".",
        "/",
        "/dev/null",
        "missing.csv",
        "s.toml",
        "sub",
        "sub/",
        "log.mcap",
        "log.db3",
        "x" * 300,
        "a\x01b.csv",
        "~/x.csv",
    ]
)
expressions = st.one_of(
    st.sampled_from(
        [
            "t",
            "0",
            "sin(t)",
            "t**2",
            "1/t",
            "log(t)",
            "sqrt(t)",
            "t**0.5",
            "abs(t-1)",
            "tan(t)",
            "1e300*t",
            "exp(1000*t)",
            "(t>1)*t",
            "atan(1/t)",
            "t if t > 0.5 else -t",
            "",
            "abs(",
            "__import__('os')",
        ]
    ),
    st.text(alphabet="-+*/()t.0123456789", min_size=1, max_size=20),
)
points = st.lists(
    st.lists(
        st.one_of(st.floats(-20, 20), st.sampled_from([0.0, 1e308, -1e-320])),
        min_size=0,
        max_size=3,
    ),
    max_size=7,
)
limits = st.sampled_from(["0", "-1", "0.5", "1e-9", "1e9", "nan"])


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    st.sampled_from(["path", "table", "waypoints", "unicycle", "spline", ""]),
    files,
    st.sampled_from(["", "/odom", "/plan", "x"]),
    expressions,
    expressions,
    st.one_of(st.just(""), expressions),
    points,
    limits,
    limits,
)
def test_hostile_reference_sections(
    kind: str, file: str, topic: str, X: str, Y: str, theta: str, pts: list, v: str, a: str
) -> None:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "sub").mkdir()
        (folder / "log.mcap").write_bytes(b"\x89MCAP0\r\n" + os.urandom(64))
        (folder / "log.db3").write_bytes(b"SQLite format 3\x00" + os.urandom(64))
        lines = [f"kind = {kind!r}" if kind != "unicycle" else ""]
        if file:
            lines.append(f"file = {file!r}")
        if topic:
            lines.append(f"topic = {topic!r}")
        if kind == "path":
            lines += [f"X_ref = {X!r}", f"Y_ref = {Y!r}"] + (
                [f"theta_ref = {theta!r}"] if theta else []
            )
        if kind in ("waypoints", ""):
            lines.append("waypoints = " + repr(pts).replace("inf", "1e400"))
        lines += [f"v_max = {v}", f"a_max = {a}", "omega_max = 0.5"]
        body = "\n".join(x.replace("'", '"') if "\\" not in x else x for x in lines)
        _load(f'base = "paper"\n[reference]\n{body}\n[simulation]\nT = 1.0\n', folder)


def test_a_hostile_table_through_the_command(tmp_path: Path) -> None:
    (tmp_path / "poses.csv").write_text("t,X,Y\n0,0,0\n1,1,nan\n")
    cfg = tmp_path / "s.toml"
    cfg.write_text('base = "paper"\n[reference]\nkind = "table"\nfile = "poses.csv"\n')
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = simulate_main(["--config", str(cfg), "--out", str(tmp_path / "o"), "--no-plots"])
    assert code == 2
    assert err.getvalue().count("\n") == 1 and "poses.csv: row 3, Y" in err.getvalue()
    assert not (tmp_path / "o").exists()
