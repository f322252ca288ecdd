"""The torchrl-stl command line: formula, demo, and one-line errors with exit code 2."""

import json

import numpy as np
import pytest

from torchrl_stl.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_formula_prints_normalised_form(capsys):
    code, out, _ = run(capsys, "formula", "F[0,2]G[0,5](V_red>0.9)", "--signals", "black,red,white,yellow")
    assert code == 0
    assert "F[0,2] G[0,5] (red > 0.9)" in out
    assert "horizon   7 (needs 8 samples)" in out


def test_formula_scores_csv_and_npy(tmp_path, capsys):
    csv = tmp_path / "sig.csv"
    csv.write_text("red,black\n0.1,0.0\n0.95,0.3\n0.5,0.2\n")
    js = tmp_path / "out.json"
    code, out, _ = run(capsys, "formula", "F[0,2] (red > 0.9)", "--signal", str(csv), "--json", str(js))
    assert code == 0 and "rho(t=0)  +0.05" in out
    data = json.loads(js.read_text())
    assert data["robustness"] == pytest.approx(0.05) and len(data["trace"]) == 3
    assert data["trace"][2] == pytest.approx(-0.4)
    npy = tmp_path / "sig.npy"
    np.save(npy, np.array([[0.0, 0.1], [0.0, 0.95]]))
    code, out, _ = run(capsys, "formula", "G (black < 0.2)", "--signal", str(npy), "--signals", "black,red")
    assert code == 0 and "rho(t=0)  +0.2" in out


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["formula", "F[0,2] (red > 0.9"], "expected ')'"),
        (["formula", "F[2,1] (red > 0.9)"], "lower bound exceeds upper bound"),
        (["formula", "blue > 1", "--signals", "red,black"], "unknown channel 'blue'"),
        (["formula", "red > 1", "--signal", "/nonexistent.csv"], "not found"),
    ],
)
def test_bad_input_is_one_line_exit_2(capsys, argv, fragment):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and fragment in err and err.startswith("torchrl-stl: error:")


def test_bad_signal_files(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("red,black\n0.1\n")
    assert run(capsys, "formula", "red > 1", "--signal", str(bad))[0] == 2
    npy = tmp_path / "x.npy"
    np.save(npy, np.zeros((3, 2)))
    code, _, err = run(capsys, "formula", "red > 1", "--signal", str(npy))
    assert code == 2 and "--signals" in err


@pytest.mark.slow
def test_demo_runs_small(tmp_path, capsys):
    code, out, _ = run(capsys, "demo", "--candidates", "200", "--out", str(tmp_path))
    assert code == 0
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert set(summary) == {"phi_a", "phi_b", "phi_c"}
    blocks = out.split("\n\n")
    for name, r in summary.items():
        assert (tmp_path / f"case_{name}.png").stat().st_size > 10_000
        assert len(r["plan"]) == 24
        # each case's printed verdicts are the ones its JSON records
        block = next(b for b in blocks if b.startswith(f"{name}:"))
        model = "satisfied on the model" if r["predicted_robustness"] > 0 else "violated on the model"
        task = "task SUCCESS" if r["task_success"] else "task failed"
        assert model in block and task in block and f"realised VFS {r['realised_robustness']:+.3f}" in block
        assert f"chance {r['success_probability']:.2f}" in block  # the shipped dynamics carry their errors


def test_zones_picture(tmp_path, capsys):
    out = tmp_path / "z.png"
    code, text, _ = run(capsys, "zones-picture", "--seed", "3", "--until-reached", "--steps-per-goal", "400",
                        "--out", str(out))
    assert code == 0 and out.stat().st_size > 5_000
    assert text.count("reached after") == 3
    code, _, err = run(capsys, "zones-picture", "--goals", "red,blue", "--out", str(out))
    assert code == 2 and "unknown colours" in err
