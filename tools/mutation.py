"""Mutation testing of the evaluation harness (issue 17): mutmut, one run per group of
tools/mutation.toml, each group's mutants tested only by the group's test files.

Every group runs in its own copy of the project, ``build/mutation/<group>/`` (git-ignored): the
package, the tests and a pyproject.toml whose ``[tool.mutmut]`` section names the group's files and
tests. mutmut mutates a further copy inside it (``mutants/``), never the working tree, and keeps
its results there: a second run re-tests only the mutants whose function or covering tests changed
(``--fresh`` starts over). The summary counts, per mutated file, the mutants killed (a test failed,
or ran out of time) among those not listed as equivalent in tools/mutation.toml.

Usage::

    python tools/mutation.py                 # every group, 2 workers; prints the table
    python tools/mutation.py --group tasks   # one group
    python tools/mutation.py --report-only   # the table of the last run, without running
    python tools/mutation.py --json build/mutation/summary.json --min-score 0.9

Needs the ``mutation`` extra (``pip install -e ".[mutation]"``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "tools" / "mutation.toml"
WORK = ROOT / "build" / "mutation"
# mutmut's exit-code classes (mutmut.__main__.status_by_exit_code) folded into what the score needs
KILLED = {"killed", "timeout", "caught by type check", "segfault"}
NOT_RUN = {"skipped", "not checked"}


def load_config(path: Path = CONFIG) -> dict:
    cfg = tomllib.loads(path.read_text())
    names = [g["name"] for g in cfg["group"]]
    if len(set(names)) != len(names):
        raise SystemExit(f"{path}: duplicate group names {names}")
    return cfg


def mutmut_section(cfg: dict, group: dict) -> str:
    """The ``[tool.mutmut]`` section of a group's copy."""
    def arr(xs):
        return "[" + ", ".join(json.dumps(x) for x in xs) + "]"

    return "\n".join([
        "", "[tool.mutmut]",
        'source_paths = ["torchrl_stl"]',
        f"only_mutate = {arr(group['mutate'])}",
        f"pytest_add_cli_args_test_selection = {arr(group['tests'])}",
        # the project's addopts collect the package's doctests too: not here
        "pytest_add_cli_args = " + arr(["-p", "no:cacheprovider", "-o", "addopts=", "-m", "not slow", "--timeout=300",
                                        *group.get("pytest_args", [])]),
        f"do_not_mutate_patterns = {arr(cfg.get('do_not_mutate_patterns', []))}",
        # a mutant that hangs (e.g. a loop that never ends) is a kill: give up on it at 4x the covering
        # tests' clean time + 10 s, not mutmut's 15x (minutes per hanging mutant)
        "timeout_multiplier = 4.0",
        "timeout_constant = 10.0",
        "",
    ])


def undecorate(source: str) -> str:
    """mutmut leaves decorated functions alone (it cannot trampoline them): ``@torch.no_grad()``
    would hide ``run_episodes`` and the planners' ``plan`` / ``score`` / ``rollout`` from it. This
    rewrites, in the copy only, each decorated function ``@d1 @d2 def f`` as ``def f`` followed by
    ``f = d1(d2(f))`` at the same indentation: the same object under the same name, once the
    definition has run (``@staticmethod`` / ``@classmethod`` stay, mutmut handles them)."""
    import ast

    lines = source.splitlines(keepends=True)
    edits = []  # (first decorator line, def line, end line, indent, name, decorator texts), 1-based
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) or not node.decorator_list:
            continue
        decos = [ast.get_source_segment(source, d) for d in node.decorator_list]
        if any(d in ("staticmethod", "classmethod") for d in decos):
            continue
        first = min(d.lineno for d in node.decorator_list)
        edits.append((first, node.lineno, node.end_lineno, " " * node.col_offset, node.name, decos))
    for first, def_line, end, indent, name, decos in sorted(edits, reverse=True):
        wrapped = name
        for d in reversed(decos):
            wrapped = f"{d}({wrapped})"
        lines.insert(end, f"{indent}{name} = {wrapped}\n")
        del lines[first - 1 : def_line - 1]
    return "".join(lines)


def prepare(cfg: dict, group: dict, fresh: bool, work: Path = WORK, baseline: bool = False) -> Path:
    """(Re)creates ``<work>/<group>/`` from the working tree; keeps mutmut's results. ``baseline``:
    without the tests written for issue 17 (tests/test_harness_*.py), for the scores before them."""
    where = work / group["name"]
    if fresh and where.exists():
        shutil.rmtree(where)
    where.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", ".pytest_cache")
    for name in ("torchrl_stl", "tests"):
        if (where / name).exists():
            shutil.rmtree(where / name)
        shutil.copytree(ROOT / name, where / name, ignore=ignore)
    for f in group["mutate"]:
        (where / f).write_text(undecorate((ROOT / f).read_text()))
    if baseline:
        group = dict(group, tests=[t for t in group["tests"] if not t.startswith("tests/test_harness_")])
    missing = [t for t in group["tests"] if not (ROOT / t.split("::")[0]).exists()]
    if missing:
        print(f"[{group['name']}] warning: test files not found, left out: {missing}", flush=True)
        group = dict(group, tests=[t for t in group["tests"] if t not in missing])
    text = (ROOT / "pyproject.toml").read_text()
    (where / "pyproject.toml").write_text(text + mutmut_section(cfg, group))
    return where


def run_group(where: Path, workers: int, names: list[str] | None = None) -> float | None:
    # the deterministic hypothesis profile without shrinking (tests/conftest.py): same verdicts, faster kills
    env = dict(os.environ, OMP_NUM_THREADS="1", MS_SKIP_ASSET_DOWNLOAD_PROMPT="1", HYPOTHESIS_PROFILE="mutation")
    env.pop("PYTHONPATH", None)  # the tests must import mutmut's copy of the package
    t0 = time.perf_counter()
    with open(where / "mutmut.log", "w") as log:
        proc = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", str(workers), *(names or [])],
                              cwd=where, env=env, stdout=log, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        print(f"mutmut failed in {where} (exit {proc.returncode}); see {where / 'mutmut.log'}", flush=True)
        return None
    return time.perf_counter() - t0


def results(where: Path, *, raw: bool = False) -> dict[str, str]:
    """``{mutant name: status}`` of a group's last run: ``status.json`` (what the driver recorded,
    see :func:`main`'s ``--retest-survivors``), else mutmut's ``.meta`` files."""
    from mutmut.stats import status_by_exit_code

    if not raw and (where / "status.json").exists():
        return json.loads((where / "status.json").read_text())
    out = {}
    for meta in sorted((where / "mutants").rglob("*.py.meta")):
        try:
            data = json.loads(meta.read_text())
        except json.JSONDecodeError:  # mutmut writes these in place: a killed run can leave one cut short
            print(f"warning: {meta} is unreadable (an interrupted run?): run this group again with --fresh")
            continue
        for name, code in data["exit_code_by_key"].items():
            out[name] = status_by_exit_code[code]
    return out


def function_hashes(where: Path) -> dict[str, str]:
    stats = where / "mutants" / "mutmut-stats.json"
    return json.loads(stats.read_text()).get("function_hashes", {}) if stats.exists() else {}


def _function(name: str) -> str:
    return name.rsplit("__mutmut_", 1)[0]


def show(where: Path, name: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=where, capture_output=True, text=True)
    return proc.stdout


def changed_lines(diff: str) -> tuple[list[str], list[str]]:
    body = [line for line in diff.splitlines() if not line.startswith(("---", "+++", "#"))]
    was = [line[1:].strip() for line in body if line.startswith("-")]
    now = [line[1:].strip() for line in body if line.startswith("+")]
    return was, now


def _lines(text: str) -> list[str]:
    return [line.strip() for line in text.strip().splitlines()]


def module_of(name: str) -> str:
    """``torchrl_stl.tasks.x_make_task__mutmut_3`` -> ``torchrl_stl/tasks.py``."""
    m = re.match(r"(.+?)\.x[_\u01c1]", name)
    return (m.group(1) if m else name.rsplit(".", 1)[0]).replace(".", "/") + ".py"


def summarise(cfg: dict, groups: list[dict], work: Path = WORK) -> tuple[list[dict], list[dict], list[str]]:
    """Per-file scores, the surviving non-equivalent mutants (with diffs), and stale equivalents."""
    equivalent = {e["mutant"]: e for e in cfg.get("equivalent", [])}
    used, rows, survivors = set(), [], []
    for group in groups:
        where = work / group["name"]
        status = results(where)
        per_file: dict[str, Counter] = {f: Counter() for f in group["mutate"]}
        for name, st in status.items():
            c = per_file.setdefault(module_of(name), Counter())
            if st in NOT_RUN:
                c["not_run"] += 1
                continue
            if st in KILLED:
                c["killed"] += 1
                continue
            diff = show(where, name)
            entry = equivalent.get(name)
            if entry is not None and changed_lines(diff) == (_lines(entry["was"]), _lines(entry["now"])):
                used.add(name)
                c["device" if entry.get("kind") == "device" else "equivalent"] += 1
                continue
            c["survived"] += 1
            survivors.append({"group": group["name"], "mutant": name, "status": st, "diff": diff})
        for f, c in per_file.items():
            tested = c["killed"] + c["survived"]
            rows.append({"group": group["name"], "file": f, "mutants": sum(c.values()), "killed": c["killed"],
                         "survived": c["survived"], "equivalent": c["equivalent"], "device_only": c["device"],
                         "not_run": c["not_run"],
                         "score": c["killed"] / tested if tested else float("nan")})
    ran = {g["name"] for g in groups}
    stale = [n for n, e in equivalent.items() if n not in used and e.get("group") in ran]
    return rows, survivors, stale


def table(rows: list[dict]) -> str:
    lines = ["| file | mutants | killed | survived | equivalent | device only | not run | score |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['file']} | {r['mutants']} | {r['killed']} | {r['survived']} | {r['equivalent']} "
                     f"| {r['device_only']} | {r['not_run']} | {100 * r['score']:.1f}% |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--group", action="append", help="run only this group (repeatable)")
    p.add_argument("--workers", type=int, default=2, help="mutmut --max-children (default 2)")
    p.add_argument("--fresh", action="store_true", help="forget the previous results and start over")
    p.add_argument("--report-only", action="store_true", help="summarise the last run without running")
    p.add_argument("--retest-survivors", action="store_true",
                   help="after adding tests: re-run only the mutants that survived the last run of each group "
                        "(its kills stand; the tests must only have been added to)")
    p.add_argument("--work", type=Path, default=WORK, help="where the groups' copies and results live")
    p.add_argument("--baseline", action="store_true",
                   help="leave out tests/test_harness_*.py (the scores before issue 17's tests)")
    p.add_argument("--json", type=Path, help="write the summary (scores, survivors' diffs, timings) here")
    p.add_argument("--min-score", type=float, default=None, help="exit 1 if a file scores below this (0..1)")
    args = p.parse_args(argv)

    cfg = load_config()
    groups = [g for g in cfg["group"] if not args.group or g["name"] in args.group]
    unknown = set(args.group or ()) - {g["name"] for g in groups}
    if unknown:
        p.error(f"unknown group(s) {sorted(unknown)}; tools/mutation.toml has {[g['name'] for g in cfg['group']]}")
    wall, failed = {}, []
    if not args.report_only:
        for g in groups:
            previous = {}
            if args.retest_survivors and (args.work / g["name"] / "mutants").exists():
                previous = results(args.work / g["name"])
            old_hashes = function_hashes(args.work / g["name"])
            where = prepare(cfg, g, args.fresh, args.work, args.baseline)
            names = sorted(n for n, st in previous.items() if st not in KILLED) if previous else None
            print(f"[{g['name']}] mutmut run in {where}"
                  + (f" ({len(names)} earlier survivors only)" if names is not None else "") + " ...", flush=True)
            took = run_group(where, args.workers, names) if names != [] else 0.0
            if took is None:
                failed.append(g["name"])
                continue
            now = results(where, raw=True)
            # a kill stands only where the function is the one that was killed (same source hash)
            hashes = function_hashes(where)
            previous = {n: st for n, st in previous.items()
                        if old_hashes.get(_function(n)) == hashes.get(_function(n)) is not None}
            new = sorted(n for n, st in now.items() if st == "not checked" and n not in previous)
            if names is not None and new:  # mutants of functions changed since the last run: run them too
                print(f"[{g['name']}] and {len(new)} new mutants ...", flush=True)
                more = run_group(where, args.workers, new)
                if more is None:
                    failed.append(g["name"])
                    continue
                took += more
                now = results(where, raw=True)
            # adding tests cannot un-kill a mutant: an earlier kill stands, the survivors get the new verdict
            merged = {n: previous[n] if previous.get(n) in KILLED else st for n, st in now.items()}
            (where / "status.json").write_text(json.dumps(merged, indent=0, ensure_ascii=False))
            wall[g["name"]] = round(took, 1)
            print(f"[{g['name']}] {took:.0f} s", flush=True)
    groups = [g for g in groups if g["name"] not in failed]
    rows, survivors, stale = summarise(cfg, groups, args.work)
    print(table(rows))
    for s in survivors:
        print(f"\nsurvived: {s['mutant']} ({s['status']})\n{s['diff']}")
    for n in stale:
        print(f"stale equivalent entry (no longer matches a surviving mutant): {n}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"scores": rows, "survivors": survivors, "stale_equivalents": stale,
                                         "wall_s": wall}, indent=1))
    if failed:
        print(f"mutmut failed for {failed}")
        return 2
    if args.min_score is not None and any(not r["score"] >= args.min_score for r in rows if r["mutants"]):
        print(f"some file scores below {args.min_score:.0%}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
