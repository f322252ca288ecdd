"""docs/RESULTS.md is what tools/results.py makes of the fragments under docs/results/<topic>/: the
committed file is regenerated exactly, a directive that names a missing file or gives no command
fails with a message naming it, and the generated cells are the values of the result files."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS_MD = ROOT / "docs" / "RESULTS.md"


def _load_results_tool():
    spec = importlib.util.spec_from_file_location("results_tool", ROOT / "tools" / "results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


results = _load_results_tool()


def test_committed_results_md_is_regenerated_exactly():
    assert results.render() == RESULTS_MD.read_text(), "docs/RESULTS.md is stale: run python tools/results.py"


def test_check_passes_on_the_committed_file(capsys):
    assert results.main(["--check"]) == 0
    assert capsys.readouterr().err == ""


def test_check_names_the_first_differing_line(tmp_path, monkeypatch, capsys):
    stale = tmp_path / "RESULTS.md"
    lines = RESULTS_MD.read_text().split("\n")
    lines[4] = "an edited line"
    stale.write_text("\n".join(lines))
    monkeypatch.setattr(results, "OUT", stale)
    assert results.main(["--check"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "at line 5" in err
    assert stale.read_text() == "\n".join(lines)  # --check writes nothing


def test_a_directive_naming_a_missing_file_fails_clearly(tmp_path):
    (tmp_path / "speed").mkdir()
    fragment = ("Some prose.\n\n<!-- table: speed/no_such_bench.json\n| a |\n|---|\n| {a} |\n"
                "cmd: python benchmarks/x.py\n-->\n")
    with pytest.raises(results.ResultsError, match=r"frag\.md:3: .*missing file: docs/results/speed/no_such_bench\.json"):
        results.expand(fragment, "frag.md")


def test_the_command_line_reports_a_missing_file_in_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "header.md").write_text("# Results\n")
    for _, fragments in results.SECTIONS:
        for frag in fragments:
            (tmp_path / frag).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / frag).write_text("### A section\n")
    (tmp_path / "speed" / "section.md").write_text("<!-- table: speed/gone.json\n| a |\n|---|\n| {a} |\ncmd: x\n-->\n")
    monkeypatch.setattr(results, "RESULTS_DIR", tmp_path)
    monkeypatch.setattr(results, "OUT", tmp_path / "RESULTS.md")
    assert results.main([]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "docs/results/speed/gone.json" in err
    assert not (tmp_path / "RESULTS.md").exists()


def test_a_table_without_its_command_fails(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "r.json").write_text(json.dumps({"a": 1.5}))
    fragment = "<!-- table: x/r.json\n| a |\n|---|\n| {a:.1f} |\n-->\n"
    saved = results.RESULTS_DIR
    results.RESULTS_DIR = tmp_path
    try:
        with pytest.raises(results.ResultsError, match="no command"):
            results.expand(fragment, "frag.md")
        fragment = fragment.replace("-->", "cmd: python make_r.py\n-->")
        assert results.expand(fragment, "frag.md") == ["| a |", "|---|", "| 1.5 |", "", "Command: `python make_r.py`"]
    finally:
        results.RESULTS_DIR = saved


def test_a_recorded_command_follows_its_table(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps({"a": [0.25, 0.5], "command": "torchrl-stl evaluate --json r.json"}))
    saved = results.RESULTS_DIR
    results.RESULTS_DIR = tmp_path
    try:
        out = results.expand("<!-- table: r.json\n| a |\n|---|\n| {a:ci} {b} |\n-->", "frag.md")
    finally:
        results.RESULTS_DIR = saved
    assert out == ["| a |", "|---|", "| [0.25, 0.50] - |", "", "Command: `torchrl-stl evaluate --json r.json`"]


def _row(label_prefix: str) -> list[str]:
    """The cells of the first RESULTS.md table row whose first cell starts with ``label_prefix``."""
    for line in RESULTS_MD.read_text().split("\n"):
        if line.startswith(f"| {label_prefix}"):
            return [c.strip() for c in line.strip("|").split("|")]
    raise AssertionError(f"no row {label_prefix!r} in docs/RESULTS.md")


def test_table_cells_are_the_values_of_their_json():
    res = ROOT / "docs" / "results"
    t2 = json.loads((res / "paper_tables" / "t2_stlsp_rs_phi2.json").read_text())
    cells = _row("STLSP (rs) phi2 ")
    assert cells[1] == f"{t2['success_rate']:.2f} [{t2['success_rate_ci95'][0]:.2f}, {t2['success_rate_ci95'][1]:.2f}]"
    assert cells[2] == f"{t2['strict_success_rate']:.2f}"
    assert cells[6] == f"{t2['task_success_rate']:.2f}"

    battery = json.loads((res / "generalisation" / "battery" / "maniskill" / "summary.json").read_text())
    response = next(r for r in battery["rows"] if r["template"] == "response")
    text = RESULTS_MD.read_text()
    lo, hi = response["task_success_rate_ci95"]
    assert (f"| response | {response['what']} | {response['task_success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | "
            f"{response['verdict_agreement']:.2f} |") in text

    zones = json.loads((res / "speed" / "bench_zones_env.json").read_text())
    row = next(r for r in zones if r["threads"] == 1 and r["B"] == 4096)
    cells = _row("1 | 4096 ")
    assert int(cells[4].replace(",", "")) == round(row["step_and_reset_sps"])


def test_every_link_to_a_result_file_resolves():
    """Each ``docs/results/...`` path and relative figure link in RESULTS.md names a file that exists."""
    text = RESULTS_MD.read_text()
    for path in set(re.findall(r"docs/results/[\w/.\-]+\.(?:json|csv|png)", text)):
        assert (ROOT / path).is_file(), path
    for target in set(re.findall(r"\]\((results/[^)\s]+)\)", text)):
        assert (ROOT / "docs" / target).is_file(), target


def test_result_files_stay_small_and_carry_no_binaries():
    """docs/results/ holds result files, fragments and figures (and the one-line refusals and lists of
    the experiment scripts, as text); trajectories and models stay in runs/."""
    files = [p for p in (ROOT / "docs" / "results").rglob("*") if p.is_file()]
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "docs/results"],
                            cwd=ROOT, capture_output=True, text=True)
    if listed.returncode == 0:  # what git would commit (a run's scratch file that .gitignore keeps out is not)
        files = [ROOT / line for line in listed.stdout.splitlines() if (ROOT / line).is_file()]
    assert files
    for p in files:
        rel = p.relative_to(ROOT)
        assert p.suffix in (".json", ".csv", ".png", ".md", ".txt"), f"{rel}: not a result, fragment or figure"
        assert p.stat().st_size <= 1 << 20, f"{rel}: over 1 MiB; keep large outputs under runs/ (not in git)"
