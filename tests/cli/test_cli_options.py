"""Bad plan / evaluate options: one line on stderr, exit code 2, before any long work."""

import pytest

from torchrl_stl.cli import main

FORMULA = "F[0,3] (red > 0.9)"
CASES = [
    (["evaluate", "--episodes", "0"], "--episodes"),
    (["evaluate", "--episodes", "-3"], "--episodes"),
    (["evaluate", "--candidates", "0"], "--candidates"),
    (["evaluate", "--candidates", "-5", "--planner", "cem"], "--candidates"),
    (["evaluate", "--iterations", "0"], "--iterations"),
    (["evaluate", "--iterations", "-2"], "--iterations"),
    (["evaluate", "--batch", "0"], "--batch"),
    (["evaluate", "--tau", "0"], "--tau"),
    (["evaluate", "--horizon", "100000000"], "--horizon"),
    (["evaluate", "--horizon", "abc"], "--horizon"),
    (["evaluate", "--eps-reach", "1.5"], "--eps-reach"),
    (["evaluate", "--eps-avoid", "-1"], "--eps-avoid"),
    (["evaluate", "--eps-avoid", "nan"], "--eps-avoid"),
    (["evaluate", "--sticky", "1"], "--sticky"),
    (["evaluate", "--switch-penalty", "-0.1"], "--switch-penalty"),
    (["evaluate", "--shield", "abc"], "--shield"),
    (["evaluate", "--json", "/nonexistent-folder/x.json"], "does not exist"),
    (["plan", FORMULA, "--candidates", "0"], "--candidates"),
    (["plan", FORMULA, "--iterations", "-2"], "--iterations"),
    (["plan", FORMULA, "--tau", "0"], "--tau"),
    (["plan", FORMULA, "--plot", "x.xyz"], "unsupported file type"),
    (["plan", FORMULA, "--plot", "/nonexistent-folder/x.png"], "does not exist"),
    (["plan", FORMULA, "--json", "/nonexistent-folder/x.json"], "does not exist"),
]


@pytest.mark.parametrize("argv,needle", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_option_is_one_line_and_exit_2(capsys, tmp_path, argv, needle):
    argv = [a.replace("/nonexistent-folder", str(tmp_path / "missing")) for a in argv]
    with pytest.raises(SystemExit) as exc:  # argparse errors exit, recipe errors return 2
        raise SystemExit(main(argv))
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err


def test_plot_folder_is_refused(capsys, tmp_path):
    code = main(["plan", FORMULA, "--plot", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "is a folder" in err and len(err.strip().splitlines()) == 1
