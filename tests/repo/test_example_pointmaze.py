"""examples/pointmaze: a user's project on the public API only, and its quick run end to end.

The quick run (``python examples/pointmaze/run.py --quick``: a short PPO run of the library's recipe on
gymnasium-robotics' PointMaze, then collect -> train-dynamics -> evaluate on the example's formula
battery with its shipped PPO skills) needs the ``examples`` extra (``make examples``); it is skipped,
saying so, without gymnasium-robotics. The checks of the example's imports need nothing.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
RUN = EXAMPLES / "pointmaze" / "run.py"

# the quick run's battery mean (CEM on 32 episodes per formula with the shipped skills) is 0.9 or more;
# this bound leaves room for another machine's float noise, not for a broken pipeline
QUICK_MIN_TASK_SUCCESS = 0.8


def _sources() -> list[Path]:
    files = sorted(EXAMPLES.rglob("*.py"))
    assert files, f"no Python files under {EXAMPLES}"
    return files


# ----- the public API only --------------------------------------------------------------------
IMPORT = re.compile(r"from\s+torchrl_stl[.\w]*\s+import\s+(\([^)]*\)|[^\n]*)")  # the imported names
PRIVATE_NAME = re.compile(r"(?<![\w.])_\w+")
PRIVATE_PATH = re.compile(r"\btorchrl_stl(\.\w+)*\._\w+")


def _private_imports(text: str) -> list[str]:
    """``from torchrl_stl... import _x`` (and ``torchrl_stl.x._y`` anywhere), as written."""
    hits = [m.group(0) for m in IMPORT.finditer(text) if PRIVATE_NAME.search(m.group(1).split("#")[0])]
    return hits + [m.group(0) for m in PRIVATE_PATH.finditer(text)]


def test_the_examples_import_no_private_torchrl_stl_name():
    found = []
    for path in _sources():
        text = path.read_text()
        found += [f"{path.relative_to(ROOT)}: {hit!r}" for hit in _private_imports(text)]
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "torchrl_stl":
                parts = node.module.split(".") + [a.name for a in node.names]
                found += [f"{path.relative_to(ROOT)}:{node.lineno}: from {node.module} import {p}"
                          for p in parts if p.startswith("_")]
            elif isinstance(node, ast.Import):
                found += [f"{path.relative_to(ROOT)}:{node.lineno}: import {a.name}" for a in node.names
                          if a.name.split(".")[0] == "torchrl_stl" and any(p.startswith("_") for p in a.name.split("."))]
    assert not found, "private torchrl_stl names in examples/:\n" + "\n".join(found)


def _module_names(tree: ast.AST) -> set[str]:
    """The local names bound to torchrl_stl modules (``import torchrl_stl.x as y``, ``from torchrl_stl
    import envs``)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "torchrl_stl":
                    names.add(a.asname or a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "torchrl_stl":
            module = importlib.import_module(node.module)
            for a in node.names:
                value = getattr(module, a.name, None)
                if isinstance(value, types.ModuleType) or importlib.util.find_spec(f"{node.module}.{a.name}"):
                    names.add(a.asname or a.name)
    return names


def _root(node: ast.AST) -> str | None:
    while isinstance(node, (ast.Attribute, ast.Subscript)):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def test_the_examples_assign_nothing_into_torchrl_stl():
    found = []
    for path in _sources():
        tree = ast.parse(path.read_text())
        modules = _module_names(tree) | {"torchrl_stl"}
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Delete)):
                targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("setattr", "delattr"):
                targets = [ast.Attribute(value=node.args[0], attr="?")] if node.args else []
            for t in targets:
                for sub in ast.walk(t):
                    if isinstance(sub, (ast.Attribute, ast.Subscript)) and _root(sub) in modules:
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(t)}")
                        break
    assert not found, "assignments into torchrl_stl modules in examples/:\n" + "\n".join(found)


def test_the_checks_catch_what_they_look_for(tmp_path):
    """The two checks above, on lines that break them."""
    bad = ["from torchrl_stl.envs import _specs", "from torchrl_stl.recipes.loading import resolve, _private",
           "from torchrl_stl.recipes import (\n    collect,\n    _hidden,\n)", "x = torchrl_stl.envs._specs.done_spec",
           "from torchrl_stl.envs._specs import done_spec"]
    assert all(_private_imports(s) for s in bad)
    assert not _private_imports("from torchrl_stl.recipes import (\n    collect,\n)\n\nimport maze\n\n__all__ = []")
    assert not _private_imports("from torchrl_stl.modules import SkillLibrary  # _not this\nx._y = 1")
    tree = ast.parse("from torchrl_stl import envs\nimport torchrl_stl.recipes as r\n"
                     "envs.get_env = None\nr.collect = 1\nsetattr(envs, 'x', 2)\ny = envs.get_env\n")
    modules = _module_names(tree)
    assert {"envs", "r"} <= modules
    hits = [n for n in ast.walk(tree) if isinstance(n, ast.Assign) and _root(n.targets[0]) in modules]
    assert len(hits) == 2  # not `y = envs.get_env`


# ----- the quick run --------------------------------------------------------------------------
@pytest.mark.timeout(900)
def test_the_pointmaze_quick_run_ends_with_a_json_summary(tmp_path):
    if importlib.util.find_spec("gymnasium_robotics") is None:
        pytest.skip("gymnasium_robotics is not installed (the examples extra: make examples)")
    if not (EXAMPLES / "pointmaze" / "skills" / "skills.pt").exists():
        pytest.skip("the example's PPO skills are not shipped yet (examples/pointmaze/skills: the full run, "
                    "python examples/pointmaze/run.py, trains them; it has not finished)")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, str(RUN), "--quick", "--out", str(tmp_path)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=840)
    assert proc.returncode == 0, proc.stderr[-4000:]
    last = proc.stdout.strip().splitlines()[-1]
    summary = json.loads(last)
    assert summary["mode"] == "quick" and summary["env"] == "pointmaze"
    assert set(summary["formulas"]) == {"reach", "sequence", "avoid", "until", "sequence_avoid"}
    assert summary["ppo"]["frames"] > 0  # the PPO recipe ran end to end
    assert summary["task_success_rate"] >= QUICK_MIN_TASK_SUCCESS, last
