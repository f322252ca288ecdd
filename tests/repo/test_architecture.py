"""The package's shape: imports run one way (no cycle; the library never imports the CLI), and
recipe functions stay short enough to read."""

import ast
from pathlib import Path

import torchrl_stl

ROOT = Path(torchrl_stl.__file__).parent
MAX_RECIPE_FUNCTION_LINES = 80
MAX_RECIPE_FILE_LINES = 225  # "about 200": a recipe's loop on one screen, the rest in named library calls
# not recipes: the configs' declarations (one field, its flag and its check per line or two)
RECIPE_FILES_BEING_SPLIT = {"configs.py"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_imports(path: Path) -> set[str]:
    """The ``torchrl_stl`` modules ``path`` imports at module level (not inside functions)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("torchrl_stl")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = ".".join(base[: len(base) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            if mod.startswith("torchrl_stl"):
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}  # `from pkg import module`
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    return {name: {m for m in _module_imports(p) if m in files and m != name} for name, p in files.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_module_level_imports_have_no_cycle():
    graph = _graph()
    assert "torchrl_stl.recipes.evaluation" in graph["torchrl_stl.cli.planning"]  # the parser sees relative imports
    assert _cycle(graph) is None


def test_only_the_cli_imports_the_cli():
    """cli -> recipes -> library: no module outside torchrl_stl.cli (and the ``python -m torchrl_stl``
    entry point) imports it, not even inside a function."""
    for path in ROOT.rglob("*.py"):
        name = _module_name(path)
        if name.startswith("torchrl_stl.cli") or name == "torchrl_stl.__main__":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                target = node.module or ""
                assert not (node.level and target.startswith("cli")), f"{name} imports the CLI"
                assert not target.startswith("torchrl_stl.cli"), f"{name} imports the CLI"
                if node.level == 2 and target == "" and any(a.name == "cli" for a in node.names):
                    raise AssertionError(f"{name} imports the CLI")


def _imports_of(path: Path, package: str) -> bool:
    """Whether ``path`` imports ``torchrl_stl.<package>`` anywhere (also inside functions)."""
    name = _module_name(path)
    base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else [])) if node.level \
                else node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        if any(t == f"torchrl_stl.{package}" or t.startswith(f"torchrl_stl.{package}.") for t in targets):
            return True
    return False


def test_the_library_never_imports_the_recipes():
    """recipes -> setup -> library: no module below the recipes (nor the setup layer) imports them,
    not even inside a function."""
    assert _imports_of(ROOT / "recipes" / "plan.py", "setup")  # the finder sees relative imports
    below = [p for p in ROOT.rglob("*.py") if not _module_name(p).startswith(("torchrl_stl.recipes", "torchrl_stl.cli"))
             and _module_name(p) != "torchrl_stl.__main__"]
    assert [p.name for p in below if _imports_of(p, "recipes")] == []


def test_the_recipes_export_the_setup_layer_and_the_configs_from_their_homes():
    """``torchrl_stl.recipes`` exports the setup layer's names (defined in :mod:`torchrl_stl.setup`), the
    planner factory's (in :mod:`torchrl_stl.modules.planners`) and the configs (in ``recipes.configs``)
    as the same objects."""
    import importlib

    import torchrl_stl.recipes as R
    from torchrl_stl import setup
    from torchrl_stl.modules import planners
    from torchrl_stl.recipes import configs

    homes = {setup: ["load_skills", "load_dynamics", "make_skill_env", "option_setup", "option_choices",
                     "AVOID_MODES", "Setup", "resolve_setup", "resolve_episode", "resolve_formula", "BETWEEN_SAMPLES"],
             planners: ["make_planner"],
             configs: ["EvaluateConfig", "PlanningOptions", "PlanConfig", "CollectConfig", "DynamicsTrainConfig",
                       "SkillTrainConfig", "DemoConfig"]}
    for home, names in homes.items():
        for name in names:
            assert name in R.__all__, name
            assert getattr(R, name) is getattr(home, name), f"recipes.{name}"
    # a recipe module's own config is the same class (its loop imports it)
    assert importlib.import_module("torchrl_stl.recipes.evaluation").EvaluateConfig is configs.EvaluateConfig


def test_recipe_functions_are_short():
    long = []
    for path in sorted((ROOT / "recipes").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_RECIPE_FUNCTION_LINES:
                    long.append(f"{path.name}:{node.lineno} {node.name} ({n} lines)")
    assert not long, f"recipe functions over {MAX_RECIPE_FUNCTION_LINES} lines: {long}"


def test_recipe_files_are_short():
    """A recipe reads like a CleanRL script: its loop on one screen, the rest in named library calls."""
    long = []
    for path in sorted((ROOT / "recipes").glob("*.py")):
        n = len(path.read_text().splitlines())
        if path.name not in RECIPE_FILES_BEING_SPLIT and n > MAX_RECIPE_FILE_LINES:
            long.append(f"{path.name} ({n} lines)")
    assert not long, f"recipe files over {MAX_RECIPE_FILE_LINES} lines: {long}"


def test_recipes_neither_print_nor_set_threads():
    for path in sorted((ROOT / "recipes").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                assert name not in ("print", "set_num_threads"), f"{path.name}:{node.lineno} calls {name}"


def test_the_tests_mirror_the_package():
    """tests/<name>/ holds the tests of the subpackage torchrl_stl.<name> (tests/repo/: the repository's
    docs, examples and shape); the tests of the top-level modules (torchrl_stl/<module>.py) sit in tests/."""
    tests = Path(__file__).resolve().parents[1]
    folders = sorted(p.name for p in tests.iterdir() if p.is_dir() and any(p.glob("test_*.py")))
    assert folders and "repo" in folders
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    assert [f for f in folders if f != "repo" and f not in packages] == []
