"""The documentation site (mkdocs.yml) builds with --strict, and its hooks (docs/hooks/) do what they say.

Skipped where the docs extra is not installed (`make docs` installs it; `make test` builds the site too).
"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HOOKS = ROOT / "docs" / "hooks"
NEEDED = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers", "mkdocs_include_markdown_plugin", "griffe")
missing = [name for name in NEEDED if importlib.util.find_spec(name) is None]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"the docs extra is not installed ({', '.join(missing)})")


def _load(name):
    spec = importlib.util.spec_from_file_location(f"docs_hooks_{name}", HOOKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
                          "--site-dir", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600,
                         env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-6000:]
    return out


def test_site_builds_strict_with_the_pages(site):
    index = (site / "index.html").read_text()
    readme_title = (ROOT / "README.md").read_text().splitlines()[0].lstrip("# ").strip()
    assert readme_title in index and "Type a formula, get a plan" in index  # the README is the home page
    assert "EnvContract" in (site / "byo-env" / "index.html").read_text()  # the tutorial
    envs = (site / "api" / "envs" / "index.html").read_text()
    assert 'id="torchrl_stl.envs.EnvContract"' in envs
    for page in ("stl", "modules", "planners", "transforms", "objectives", "recipes", "ltl", "data", "metrics",
                 "execute", "viz", "errors", "setup", "runs", "configs", "baselines"):
        assert (site / "api" / page / "index.html").exists(), page


def test_recipes_page_lists_the_lazy_exports(site):
    from torchrl_stl import recipes

    page = (site / "api" / "recipes" / "index.html").read_text()
    for name in recipes.__all__:
        home = recipes._EXPORTS[name]
        if home.startswith(".."):  # a name of a layer below (torchrl_stl.setup): a link to its page
            assert f'href="../{home[2:]}/"' in page and f"<code>{name}</code>" in page, name
        else:
            assert f'id="torchrl_stl.recipes.{home}.{name}"' in page, name


def test_sphinx_roles_become_links(site):
    # :class:`~torchrl_stl.envs.EnvContract` in torchrl_stl.recipes' docstring: a link to the envs page
    page = (site / "api" / "recipes" / "index.html").read_text()
    assert 'href="../envs/#torchrl_stl.envs.EnvContract"' in page
    assert ":class:`" not in page and ":func:`" not in page


def test_links_outside_docs_become_repository_paths():
    pages = _load("pages")
    docs, root = ROOT / "docs", ROOT
    line = "[the benchmark](../benchmarks/stl_robustness.py), [../Makefile](../Makefile), [README](../README.md#x)"
    assert pages._rewrite_line(line, docs, docs, root) == (
        "the benchmark (`benchmarks/stl_robustness.py`), `Makefile`, [README](index.md#x)")
    kept = "[RESULTS](RESULTS.md#a) `[code](../Makefile)` [gone](../no_such_file.py) [web](https://pytorch.org)"
    assert pages._rewrite_line(kept, docs, docs, root) == kept


def test_google_entries_split_and_notes_move_out_of_the_section():
    griffe_docstrings = _load("griffe_docstrings")
    text = ("Summary.\n\nArgs:\n    a, b: the keys,\n        read and written.\n    c (int): a count.\n"
            "    (others: see X)\n\nReturns:\n    a value.")
    assert griffe_docstrings._split_entries(text) == (
        "Summary.\n\nArgs:\n    a: the keys,\n        read and written.\n    b: the keys,\n        read and written.\n"
        "    c (int): a count.\n\n(others: see X)\n\nReturns:\n    a value.")
    assert griffe_docstrings._literal_blocks("Usage::\n\n    x = 1\n") == "Usage:\n\n    x = 1\n"
