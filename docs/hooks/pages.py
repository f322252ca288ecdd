"""MkDocs hooks of the documentation site (``hooks:`` in mkdocs.yml).

- ``<!-- lazy-exports: torchrl_stl.recipes -->`` in a page becomes one mkdocstrings block per name of
  that package's ``_EXPORTS`` (the names its ``__init__`` imports on first use; ``..x`` names the
  sibling package ``x``), read from the source file, so the page lists what the package exports today.
- A relative link to a file of the repository outside ``docs/`` (``[the benchmark](../benchmarks/x.py)``,
  or a link of README.md included in the home page) has no page on the site: it becomes its text
  followed by the repository path as code (``the benchmark (`benchmarks/x.py`)``), so the text stays
  and ``--strict`` does not fail on it (a link to README.md goes to the home page, which includes
  it). A relative link to a path that exists nowhere is left alone:
  MkDocs reports it.
"""

from __future__ import annotations

import ast
import posixpath
import re
from pathlib import Path

_LAZY = re.compile(r"^<!--\s*lazy-exports:\s*(?P<module>[\w.]+)\s*-->\s*$", re.M)
# [text](target) and ![alt](target), not inside inline code; target without spaces, optional "title"
_LINK = re.compile(r"(?P<bang>!?)\[(?P<text>[^\]\n]*)\]\((?P<target>[^)\s]+)(?P<title>\s+\"[^\"]*\")?\)")
_FENCE = re.compile(r"^(\s*)(```|~~~)")


def on_page_markdown(markdown: str, page, config, files) -> str:
    root = Path(config["config_file_path"]).parent
    markdown = _LAZY.sub(lambda m: _lazy_exports(root, m["module"]), markdown)
    return _outside_links(markdown, page, config, root)


def _lazy_exports(root: Path, module: str) -> str:
    init = root.joinpath(*module.split("."), "__init__.py")
    exports: dict[str, str] = {}
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "_EXPORTS" for t in node.targets):
            exports = ast.literal_eval(node.value)
    if not exports:
        raise ValueError(f"{init}: no _EXPORTS dict for the lazy-exports block")
    blocks = []
    parent = module.rsplit(".", 1)[0]
    siblings: dict[str, list[str]] = {}
    for name, submodule in exports.items():
        if submodule.startswith(".."):  # the sibling package torchrl_stl.x: documented on its own page
            siblings.setdefault(submodule[2:], []).append(name)
            continue
        blocks.append(f"::: {module}.{submodule}.{name}\n    options:\n      heading_level: 2\n"
                      f"      show_root_full_path: false\n")
    for sibling, names in siblings.items():
        blocks.append(f"Also exported here, from [{parent}.{sibling}]({sibling}.md): "
                      + ", ".join(f"`{n}`" for n in names) + ".\n")
    return "\n".join(blocks)


def _outside_links(markdown: str, page, config, root: Path) -> str:
    docs = Path(config["docs_dir"]).resolve()
    src_dir = (docs / page.file.src_uri).parent
    out, fenced = [], False
    for line in markdown.split("\n"):
        if _FENCE.match(line):
            fenced = not fenced
        if not fenced and "](" in line:
            line = _rewrite_line(line, src_dir, docs, root.resolve())
        out.append(line)
    return "\n".join(out)


def _rewrite_line(line: str, src_dir: Path, docs: Path, root: Path) -> str:
    # leave inline code alone: split on backtick spans
    parts = re.split(r"(`+[^`]*`+)", line)
    for i in range(0, len(parts), 2):
        parts[i] = _LINK.sub(lambda m: _rewrite(m, src_dir, docs, root), parts[i])
    return "".join(parts)


def _rewrite(match: re.Match, src_dir: Path, docs: Path, root: Path) -> str:
    target = match["target"]
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith(("#", "/")):
        return match.group(0)  # a URL, an anchor, a site-absolute path
    path = target.split("#", 1)[0]
    if not path:
        return match.group(0)
    resolved = Path(posixpath.normpath((src_dir / path).as_posix()))
    inside_docs = resolved == docs or docs in resolved.parents
    if inside_docs or not resolved.exists() or root not in resolved.parents and resolved != root:
        return match.group(0)
    rel = resolved.relative_to(root).as_posix() + ("/" if resolved.is_dir() else "")
    if rel == "README.md" and not match["bang"]:  # the home page includes it
        anchor = target[len(path):]
        return f"[{match['text']}]({posixpath.relpath((docs / 'index.md').as_posix(), src_dir.as_posix())}{anchor})"
    text = match["text"].strip()
    if match["bang"]:
        return f"{text or rel} (`{rel}`)"
    bare = text.strip("`")
    if not bare or bare.rstrip("/") == rel.rstrip("/") or Path(posixpath.normpath((src_dir / bare).as_posix())) == resolved:
        return f"`{rel}`"
    return f"{match['text']} (`{rel}`)"
