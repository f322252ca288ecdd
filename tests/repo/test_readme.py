"""The README's "pieces" section runs as written, and its own-planner example gives the CLI's JSON."""

import json
import re
from pathlib import Path

import pytest

from torchrl_stl.cli import main
from torchrl_stl.modules.planners import PLANNERS

README = Path(__file__).resolve().parents[2] / "README.md"
TIMINGS = ("planning_time_s_per_episode", "wall_s", "sources")  # sources: where each value came from (here a
# given skill_env, there the CLI's options), not what was run


def _pieces_blocks() -> list[str]:
    text = README.read_text()
    section = text[text.index("## The pieces"):]
    section = section[: section.index("\n## ", 1)]
    return re.findall(r"```python\n(.*?)```", section, re.S)


def test_pieces_section_has_the_blocks():
    blocks = _pieces_blocks()
    assert len(blocks) == 2
    assert "TransformedEnv(SkillEnv(ZoneEnv(" in blocks[1] and "skill_env=env" in blocks[1]


def test_first_pieces_block_runs(capsys):
    scope = {}
    exec(compile(_pieces_blocks()[0], str(README), "exec"), scope)
    out = capsys.readouterr().out.strip()
    options, plan = scope["options"], scope["plan"]
    # it printed the first option of env 0 and the low-level trace of one step: 16 envs x tau 100 positions
    assert out == f"{options.label(int(plan.skills[0, 0]))} torch.Size([16, 100, 2])"


@pytest.fixture
def unregister_greedy():
    yield
    PLANNERS.pop("greedy", None)


def test_own_planner_and_env_give_the_cli_json(tmp_path, capsys, unregister_greedy):
    scope = {}
    exec(compile(_pieces_blocks()[1], str(README), "exec"), scope)
    res = json.loads(json.dumps(scope["res"]))
    command = re.search(r"#\s+torchrl-stl (evaluate .*?--json) res\.json", _pieces_blocks()[1]).group(1).split()
    js = tmp_path / "cli.json"
    assert main([*command, str(js)]) == 0
    capsys.readouterr()
    cli = json.loads(js.read_text())
    assert res["planner"] == cli["planner"] == "greedy" and res["episodes"] == 4
    assert {k: v for k, v in res.items() if k not in TIMINGS} == {k: v for k, v in cli.items() if k not in TIMINGS}
