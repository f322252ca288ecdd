"""Every error path of ``torchrl-stl formula``: exit code 2, one line on stderr, no traceback,
never a plausible wrong number; plus a fuzz test that no input gives a traceback."""

import math
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torchrl_stl.cli import main

from strategies import formulas

# name -> (files to create {name: bytes | callable(path)}, argv (with {d} = the folder), fragment of the message)
CASES = {
    "short-signal": ({"s.csv": b"red\n0.1\n0.1\n0.1\n"}, ["G[5,10] (red > 0.9)", "--signal", "{d}/s.csv"],
                     "has 3 samples but the formula needs 11"),
    "short-unbounded": ({"s.csv": b"red\n0.1\n0.1\n"}, ["F[4,inf] (red > 0.9)", "--signal", "{d}/s.csv"],
                        "has 2 samples but the formula needs 5"),
    "nan-csv": ({"s.csv": b"red,black\n0.1,0.2\n0.3,nan\n"}, ["red > 0", "--signal", "{d}/s.csv"],
                "line 3, column black: 'nan' is not a finite number"),
    "inf-csv": ({"s.csv": b"red\n-inf\n"}, ["red > 0", "--signal", "{d}/s.csv"], "'-inf' is not a finite number"),
    "nan-npy": ({"s.npy": lambda p: np.save(p, np.array([[0.1, np.nan]]))},
                ["a > 0", "--signal", "{d}/s.npy", "--signals", "a,b"], "contains NaN at t = 0, channel 1 ('b')"),
    "inf-npy": ({"s.npy": lambda p: np.save(p, np.array([[0.1], [np.inf]]))},
                ["a > 0", "--signal", "{d}/s.npy", "--signals", "a"], "contains +inf at t = 1"),
    "duplicate-header": ({"s.csv": b"red,black,red\n1,2,3\n"}, ["red > 0", "--signal", "{d}/s.csv"],
                         "duplicate column names in the header: red"),
    "empty-header-name": ({"s.csv": b"red,,black\n1,2,3\n"}, ["red > 0", "--signal", "{d}/s.csv"],
                          "header column 2 has no name"),
    "numeric-header": ({"s.csv": b"0.1,0.2\n0.3,0.4\n"}, ["red > 0", "--signal", "{d}/s.csv"],
                       "the header row must name the channels"),
    "unknown-channel": ({"s.csv": b"red,black\n1,2\n"}, ["blue > 0", "--signal", "{d}/s.csv"],
                        "unknown channel 'blue'"),
    "missing-column": ({"s.csv": b"red,black\n1,2\n"}, ["red > 0", "--signal", "{d}/s.csv", "--signals", "red,blue"],
                       "no column for the channels blue"),
    "non-numeric": ({"s.csv": b"red,black\n1,2\n3,abc\n"}, ["red > 0", "--signal", "{d}/s.csv"],
                    "line 3, column black: 'abc' is not a number"),
    "empty-cell": ({"s.csv": b"red,black\n1,\n"}, ["red > 0", "--signal", "{d}/s.csv"], "'' is not a number"),
    "ragged-row": ({"s.csv": b"red,black\n0.1\n"}, ["red > 0", "--signal", "{d}/s.csv"],
                   "line 2 has 1 values, the header has 2"),
    "empty-file": ({"s.csv": b""}, ["red > 0", "--signal", "{d}/s.csv"], "empty file"),
    "blank-file": ({"s.csv": b"\n  \n\n"}, ["red > 0", "--signal", "{d}/s.csv"], "empty file"),
    "header-only": ({"s.csv": b"red,black\n"}, ["red > 0", "--signal", "{d}/s.csv"], "no data rows"),
    "binary-file": ({"s.csv": bytes(range(256)) * 4}, ["red > 0", "--signal", "{d}/s.csv"], "a binary file"),
    "utf16": ({"s.csv": "red,schwarz\n1,2\n".encode("utf-16")}, ["red > 0", "--signal", "{d}/s.csv"],
              "UTF-16 text; save the CSV as UTF-8"),
    "latin1": ({"s.csv": "r\xe9d\n1\n".encode("latin-1")}, ["red > 0", "--signal", "{d}/s.csv"], "not UTF-8 text"),
    "directory": ({"dir.csv": "dir"}, ["red > 0", "--signal", "{d}/dir.csv"], "is a directory"),
    "not-found": ({}, ["red > 0", "--signal", "{d}/nope.csv"], "signal file not found"),
    "pickled-npy": ({"s.npy": lambda p: np.save(p, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)},
                    ["a > 0", "--signal", "{d}/s.npy", "--signals", "a"], "pickled Python objects"),
    "raw-pickle-as-npy": ({"s.npy": pickle.dumps([[1.0, 2.0]])}, ["a > 0", "--signal", "{d}/s.npy", "--signals", "a,b"],
                          "not a .npy file"),
    "npz-as-npy": ({"s.npy": lambda p: np.savez(open(p, "wb"), a=np.zeros((2, 2)))},
                   ["a > 0", "--signal", "{d}/s.npy", "--signals", "a,b"], "an .npz archive"),
    "npy-3d": ({"s.npy": lambda p: np.save(p, np.zeros((2, 3, 4)))}, ["a > 0", "--signal", "{d}/s.npy", "--signals", "a"],
               "expected a [T, k] array (time, channels), got shape (2, 3, 4)"),
    "npy-1d": ({"s.npy": lambda p: np.save(p, np.zeros(5))}, ["a > 0", "--signal", "{d}/s.npy", "--signals", "a"],
               "got shape (5,)"),
    "npy-empty": ({"s.npy": lambda p: np.save(p, np.zeros((0, 2)))}, ["a > 0", "--signal", "{d}/s.npy", "--signals", "a,b"],
                  "empty array"),
    "npy-strings": ({"s.npy": lambda p: np.save(p, np.array([["x", "y"]]))},
                    ["a > 0", "--signal", "{d}/s.npy", "--signals", "a,b"], "expected numbers"),
    "npy-truncated": ({"s.npy": lambda p: (np.save(p, np.zeros((50, 2))), p.write_bytes(p.read_bytes()[:200]))},
                      ["a > 0", "--signal", "{d}/s.npy", "--signals", "a,b"], "not a readable .npy array"),
    "npy-wrong-width": ({"s.npy": lambda p: np.save(p, np.zeros((3, 2)))},
                        ["a > 0", "--signal", "{d}/s.npy", "--signals", "a"], "2 columns but 1 --signals given"),
    "npy-no-names": ({"s.npy": lambda p: np.save(p, np.zeros((3, 2)))}, ["a > 0", "--signal", "{d}/s.npy"],
                     "pass --signals"),
    "bad-formula": ({}, ["F[0,2] (red > 0.9"], "expected ')'"),
    "infinite-threshold": ({}, ["red > 1e999"], "is not a finite number"),
    "huge-bound": ({}, ["F[0,1" + "0" * 40 + "] (red > 0)"], "too large"),
    "signals-keyword": ({}, ["a > 0", "--signals", "a,F"], "invalid channel names"),
    "signals-duplicate": ({}, ["a > 0", "--signals", "a,b,a"], "duplicate channel names"),
    "signals-empty-name": ({}, ["a > 0", "--signals", "a,,b"], "empty channel name"),
    "json-is-directory": ({"s.csv": b"red\n1\n"}, ["red > 0", "--signal", "{d}/s.csv", "--json", "{d}"], "cannot write"),
}


def make_files(d: Path, files: dict) -> None:
    for name, content in files.items():
        p = d / name
        if content == "dir":
            p.mkdir()
        elif callable(content):
            content(p)
        else:
            p.write_bytes(content)


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_error_is_one_line_exit_2(case, tmp_path, capsys):
    files, argv, fragment = CASES[case]
    make_files(tmp_path, files)
    code = main(["formula", *[a.format(d=tmp_path) for a in argv]])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and err.endswith("\n") and err.startswith("torchrl-stl: error: "), err
    assert "Traceback" not in err and fragment in err, err
    assert out == ""  # no partial result: in particular no robustness number
    if "--signal" in argv and case not in ("unknown-channel", "json-is-directory"):
        assert any(n in err for n in list(files) + ["nope.csv"]), err  # names the file


def test_bom_csv_is_accepted(tmp_path, capsys):
    csv = tmp_path / "bom.csv"
    csv.write_bytes("\ufeffred,black\r\n0.95,0.1\r\n\r\n0.5,0.2\r\n".encode("utf-8"))
    code = main(["formula", "F[0,1] (red > 0.9)", "--signal", str(csv)])
    out, err = capsys.readouterr()
    assert code == 0 and err == "" and "rho(t=0)  +0.05" in out and "T = 2, k = 2" in out


def test_allow_short_uses_the_documented_convention(tmp_path, capsys):
    csv = tmp_path / "s.csv"
    csv.write_text("red\n0.1\n0.1\n0.1\n")
    code = main(["formula", "G[5,10] (red > 0.9)", "--signal", str(csv), "--allow-short"])
    out, _ = capsys.readouterr()
    assert code == 0 and "rho(t=0)  +inf" in out and "windows clipped to the trace" in out
    code = main(["formula", "F[5,10] (red > 0.9)", "--signal", str(csv), "--allow-short"])
    out, _ = capsys.readouterr()
    assert code == 0 and "rho(t=0)  -inf" in out
    code = main(["formula", "F[0,10] (red > 0.9)", "--signal", str(csv), "--allow-short"])
    out, _ = capsys.readouterr()
    assert code == 0 and "rho(t=0)  -0.8" in out


def test_exactly_long_enough_is_scored(tmp_path, capsys):
    csv = tmp_path / "s.csv"
    csv.write_text("red\n" + "0.95\n" * 11)
    code = main(["formula", "G[5,10] (red > 0.9)", "--signal", str(csv)])
    out, _ = capsys.readouterr()
    assert code == 0 and "rho(t=0)  +0.05" in out and "clipped" not in out


@pytest.mark.parametrize("text", ["!" * 10_000 + "(red > 0.5)", "(" * 10_000 + "red > 0.5" + ")" * 10_000,
                                  " & ".join(["red > 0.1"] * 2_000), " -> ".join(["red > 0.1"] * 2_000)])
def test_deep_formulas_through_the_cli(text, tmp_path, capsys):
    csv = tmp_path / "s.csv"
    csv.write_text("red\n0.6\n0.6\n")
    code = main(["formula", text, "--signal", str(csv)])
    out, err = capsys.readouterr()
    assert code == 0 and err == "" and "rho(t=0)" in out


def run_cli(*argv):
    code = "import sys; from torchrl_stl.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, "formula", *argv],
                          capture_output=True, text=True, timeout=300)


def test_subprocess_errors_are_one_line(tmp_path):
    np.save(tmp_path / "p.npy", np.array([object()], dtype=object), allow_pickle=True)
    for argv, fragment in (
        (["a > 0", "--signal", str(tmp_path / "p.npy"), "--signals", "a"], "pickled"),
        (["(" * 20_000 + "red > 0" + ")" * 20_000 + " &"], "expected a formula"),
    ):
        r = run_cli(*argv)
        assert r.returncode == 2 and r.stdout == "", r
        assert r.stderr.count("\n") == 1 and fragment in r.stderr and "Traceback" not in r.stderr, r.stderr


# ----- fuzz: no input gives a traceback ---------------------------------------------------------
GARBAGE = list("FGU!~&|-><=()[],.0123456789 ab_V") + ["inf", "true", "until", "->", "1e999", "nan", "F[0,3]",
                                                       "U[1,2]", "a > 0.5", "(b < 0.2)", "G[2,inf]", "\n"]
texts = st.one_of(
    formulas(depth=3, signals=("a", "b")).map(str),
    st.lists(st.sampled_from(GARBAGE), max_size=20).map(" ".join),
    st.text(max_size=30),
)
cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.sampled_from(["", "x", "1e999", " 2 "]),
                  st.integers(-3, 3).map(str))
csv_files = st.tuples(
    st.sampled_from(["a,b", "b,a", "a", "a,a", "a,b,c", "", "\ufeffa,b", "1,2"]),
    st.lists(st.lists(cells, min_size=1, max_size=3), max_size=6),
).map(lambda p: (p[0] + "\n" + "".join(",".join(r) + "\n" for r in p[1])).encode("utf-8"))
npy_arrays = st.integers(0, 8).flatmap(lambda T: st.lists(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=2, max_size=2),
    min_size=T, max_size=T)).map(lambda rows: np.array(rows, dtype=np.float64).reshape(len(rows), 2))


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=texts, kind=st.sampled_from(["none", "csv", "npy"]), csv=csv_files, arr=npy_arrays,
       signals=st.sampled_from([None, "a,b", "a", "b,a", "a,,b"]), allow_short=st.booleans())
def test_formula_never_tracebacks(capsys, text, kind, csv, arr, signals, allow_short):
    if text.startswith("-"):
        text = " " + text  # argparse would read it as an option
    with tempfile.TemporaryDirectory() as d:
        argv = ["formula", text]
        if kind == "csv":
            (Path(d) / "s.csv").write_bytes(csv)
            argv += ["--signal", f"{d}/s.csv"]
        elif kind == "npy":
            np.save(Path(d) / "s.npy", arr)
            argv += ["--signal", f"{d}/s.npy"]
        if signals is not None:
            argv += ["--signals", signals]
        if allow_short:
            argv.append("--allow-short")
        code = main(argv)
    out, err = capsys.readouterr()
    assert code in (0, 2)
    assert "Traceback" not in err
    if code == 2:
        assert err.count("\n") == 1 and err.startswith("torchrl-stl: error: ") and out == ""
    else:
        assert err == ""
        if "rho(t=0)" in out:  # a number is printed only for a finite signal that is long enough
            rho = out.split("rho(t=0)")[1].split()[0]
            assert rho != "nan" and not math.isnan(float(rho))
            if not allow_short:
                assert "clipped" not in out
