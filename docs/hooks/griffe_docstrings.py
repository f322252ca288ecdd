"""Griffe extension of the documentation site: the package's docstrings as mkdocstrings renders them.

The docstrings are Google style with Sphinx's roles and literal blocks; mkdocstrings renders Markdown.
Once the package is loaded (every module, so every name can be resolved), this extension:

- turns the roles (``:class:`~torchrl_stl.envs.EnvContract```, ``:func:`parse```, ``:meth:`.bind```, ...)
  into mkdocs-autorefs cross-references, resolved like Sphinx does: a dotted path as written, a bare
  or relative name in the scope of the object whose docstring it is. A target that exists links to
  its entry where the API reference renders it, and reads as code where it does not (a private
  helper, an object of torch or torchrl); a target that does not exist in the package is a broken
  reference: a warning, which fails ``mkdocs build --strict``;
- ends Sphinx literal-block introductions (``text::``) with one colon (the block itself, indented,
  is already a Markdown code block);
- splits the Google "Args" entries that document several parameters at once (``a, b: the keys``)
  into one entry per parameter, and moves notes written as entries (``(others: see X)``) out of the
  section into the paragraph after it, so that every entry names one parameter of the signature;
- hides the undocumented attributes of classes (the site lists every exported name, documented
  or not; ``self.seed = seed`` or a dataclass field already described in the class's "Attributes"
  section would only repeat it);
- gives a package whose ``__init__`` exports names lazily (a ``_EXPORTS`` dict of name -> submodule,
  read by a module ``__getattr__``, as ``torchrl_stl.recipes`` does) those names as members, so
  ``::: torchrl_stl.recipes`` renders its ``__all__`` like any other package.
"""

from __future__ import annotations

import ast
import html
import re

from griffe import Alias, Extension, Module, Object, logger

_ROLE = re.compile(r":(?:py:)?(class|func|meth|attr|mod|data|exc|obj|const):`(?P<body>[^`]+)`")
# a Google section header (the Args-like ones hold one entry per parameter)
_SECTION = re.compile(r"^(?P<indent>\s*)(?P<name>[A-Z][A-Za-z ]*):\s*$")
_PARAM_SECTIONS = {"Args", "Arguments", "Parameters", "Params", "Keyword Args", "Keyword Arguments",
                   "Other Parameters", "Other Args", "Other Arguments"}
_ENTRY = re.compile(r"^(?P<names>[^:(]+?|\(.*?)(?P<type>\s*\([^)]*\))?:(?P<rest>\s.*|)$")
# the kinds of object each role names (``:func:`evaluate``` is the function, not the module of that name)
_ROLE_KINDS = {"class": {"class"}, "exc": {"class"}, "func": {"function"}, "meth": {"function"},
               "mod": {"module"}, "attr": {"attribute"}, "data": {"attribute"}, "const": {"attribute"}}
_IDENT = re.compile(r"^\*{0,2}[A-Za-z_][A-Za-z0-9_]*$")


class SphinxDocstrings(Extension):
    """Rewrite the loaded package's docstrings for mkdocstrings (see the module docstring).

    Args:
        packages: the packages whose docstrings are rewritten and whose names are resolved (a dotted
            name of any other package is external: code, linked only where an inventory has it).
        known_broken: references known not to resolve, ``{object path: [role target, ...]}``: rendered
            as code with no warning, until the docstring is fixed and the entry removed.
    """

    def __init__(self, packages: list[str] | None = None, known_broken: dict | None = None) -> None:
        super().__init__()
        self.packages = set(packages or ["torchrl_stl"])
        self.known_broken = {path: set(targets) for path, targets in (known_broken or {}).items()}
        self.by_name: dict[str, list[Object]] = {}

    def on_package(self, *, pkg: Module, **kwargs) -> None:
        if pkg.name not in self.packages:
            return
        for module in _walk_modules(pkg):
            _add_lazy_exports(module)
        for obj in _walk(pkg):
            self.by_name.setdefault(obj.name, []).append(obj)
            # ``show_if_no_docstring`` lists every exported name, documented or not; an undocumented
            # attribute of a class (``self.seed = seed``, a dataclass field the class's "Attributes"
            # section describes) is noise there
            if obj.is_attribute and obj.docstring is None and obj.parent is not None and obj.parent.is_class:
                obj.public = False
        for obj in _walk(pkg):
            if obj.docstring is None:
                continue
            value = obj.docstring.value
            value = _literal_blocks(value)
            value = _split_entries(value)
            value = _ROLE.sub(lambda m: self._crossref(obj, m), value)
            obj.docstring.value = value

    # -- roles -------------------------------------------------------------------------------------
    def _crossref(self, obj: Object, match: re.Match) -> str:
        body = re.sub(r"\s+", "", match["body"]) if "\n" in match["body"] else match["body"].strip()
        if "{" in body or " " in body:  # a template (``{cls.__name__}``) or not a name: plain code
            return f"``{body.lstrip('~')}``"
        short = body.startswith("~")
        target = body.lstrip("~")
        title = target.rsplit(".", 1)[-1] if short else target.lstrip(".")
        code = f"<code>{html.escape(title)}</code>"
        path = self._resolve(obj, target, match.group(1))
        if path is None:
            if target in self.known_broken.get(obj.path, ()):
                return code
            where = f"{obj.relative_filepath}:{obj.docstring.lineno}"
            if target.split(".", 1)[0] in self.packages or "." not in target.lstrip(".") or target.startswith("."):
                if "." in target or not _external_bases(obj):
                    logger.warning(f"{where}: unresolved reference {match.group(0)} in the docstring of {obj.path}")
                    return f'<autoref identifier="{html.escape(target)}">{code}</autoref>'
                return code  # a bare name inherited from a library class (``forward``, ``set_keys``)
            path = target  # external (torch, torchrl, typing...): a link only where an inventory has it
        return f'<autoref identifier="{html.escape(path)}" optional>{code}</autoref>'

    def _resolve(self, obj: Object, target: str, role: str) -> str | None:
        """The full path of ``target`` seen from ``obj``'s docstring, or None where it does not exist."""
        collection = obj.modules_collection
        module = obj if obj.is_module else obj.module
        if target.startswith("."):  # Sphinx's relative form: ``.training.run_folder``, ``.bind``
            package = module if module.is_package else module.parent
            for base in (obj, obj.parent, module, package):
                if base is not None and _exists(collection, f"{base.path}{target}"):
                    return f"{base.path}{target}"
            return self._search(target.lstrip("."), module, role)
        head, _, tail = target.partition(".")
        if head in self.packages:
            if _exists(collection, target):
                return target
            # moved: the same name, found once elsewhere in the package (like Sphinx's search)
            return self._search(target.rsplit(".", 1)[-1], module, role)
        for where in (obj, obj.parent):
            if where is None:
                continue
            try:
                base = where.resolve(head)
            except Exception:  # noqa: BLE001 - NameResolutionError, or an alias that does not resolve
                continue
            path = f"{base}.{tail}" if tail else base
            if _exists(collection, path):
                return path
        cls = obj if obj.is_class else obj.parent if obj.parent is not None and obj.parent.is_class else None
        if cls is not None and not tail:  # a member of the class, inherited from a class of the package
            for base in _package_mro(cls):
                if head in base.members:
                    return f"{base.path}.{head}"
        return self._search(target, module, role)

    def _search(self, target: str, module: Module, role: str) -> str | None:
        """``Name`` or ``Name.member``: the one object of that name in ``module``, else in the package."""
        head, _, tail = target.partition(".")
        found = [o for o in self.by_name.get(head, []) if not tail or _exists(o.modules_collection, f"{o.path}.{tail}")]
        kind = _ROLE_KINDS.get(role) if not tail else None
        if kind and any(o.kind.value in kind for o in found):
            found = [o for o in found if o.kind.value in kind]
        for scope in ([o for o in found if o.module is module], found):
            if len({o.path for o in scope}) == 1:
                return f"{scope[0].path}.{tail}" if tail else scope[0].path
        return None


def _package_mro(cls: Object):
    """``cls`` and its base classes that the loaded packages hold."""
    seen, todo = [], [cls]
    while todo:
        c = todo.pop(0)
        if c.path in {s.path for s in seen}:
            continue
        seen.append(c)
        try:
            todo.extend(c.resolved_bases)
        except Exception:  # noqa: BLE001
            pass
    return seen


def _external_bases(obj: Object) -> bool:
    """Whether the class of this docstring (or the module's classes) derive from a class outside the packages."""
    cls = obj if obj.is_class else obj.parent if obj.parent is not None and obj.parent.is_class else None
    classes = [cls] if cls is not None else [m for m in obj.members.values() if not m.is_alias and m.is_class]
    for c in classes:
        for base in _package_mro(c):
            if len(base.resolved_bases) < len(base.bases):
                return True
    return False


def _exists(collection, path: str) -> bool:
    try:
        obj = collection[path]
        if obj.is_alias:
            obj.final_target  # noqa: B018 - raises where the alias does not resolve
        return True
    except Exception:  # noqa: BLE001 - KeyError or an alias resolution error
        return False


def _walk_modules(module: Module):
    yield module
    for member in list(module.members.values()):
        if not member.is_alias and member.is_module:
            yield from _walk_modules(member)


def _walk(obj: Object):
    yield obj
    for member in list(obj.members.values()):
        if not member.is_alias:
            yield from _walk(member)


def _add_lazy_exports(module: Module) -> None:
    """``_EXPORTS = {"name": "submodule", ...}`` (names imported on first use) as the module's members."""
    exports = module.members.get("_EXPORTS")
    if exports is None or exports.is_alias or exports.value is None:
        return
    try:
        table = ast.literal_eval(str(exports.value))
    except (ValueError, SyntaxError):
        return
    if not isinstance(table, dict):
        return
    for name, submodule in table.items():
        # a name that is also a submodule (``evaluate``) stays the submodule: its objects keep their paths
        if name not in module.members:
            module.set_member(name, Alias(name, f"{module.path}.{submodule}.{name}", parent=module))
    if not module.exports:
        module.exports = sorted(table)


# -- docstring text -------------------------------------------------------------------------------------
def _literal_blocks(text: str) -> str:
    """``Usage::`` + an indented block (reST) -> ``Usage:`` + the block (already a Markdown code block)."""
    lines = text.split("\n")
    for i, line in enumerate(lines[:-1]):
        if line.rstrip().endswith("::") and not lines[i + 1].strip():
            stripped = line.rstrip()[:-2].rstrip()
            lines[i] = f"{stripped}:" if stripped else ""
    return "\n".join(lines)


def _split_entries(text: str) -> str:
    """One Args entry per parameter; notes written as entries move after the section."""
    lines = text.split("\n")
    out: list[str] = []
    section_indent: int | None = None  # indentation of the current parameter section's header
    entry_indent: int | None = None
    pending_notes: list[str] = []
    i = 0

    def flush_notes():
        if pending_notes:
            if out and out[-1].strip():
                out.append("")
            out.extend(" " * (section_indent or 0) + note for note in pending_notes)
            out.append("")
            pending_notes.clear()

    while i < len(lines):
        line = lines[i]
        indent = len(line) - len(line.lstrip())
        header = _SECTION.match(line)
        if section_indent is not None and line.strip() and indent <= section_indent:
            flush_notes()
            section_indent = entry_indent = None
        if header and header["name"] in _PARAM_SECTIONS:
            section_indent, entry_indent = len(header["indent"]), None
            out.append(line)
            i += 1
            continue
        if section_indent is None or not line.strip():
            out.append(line)
            i += 1
            continue
        if entry_indent is None:
            entry_indent = indent
        if indent != entry_indent:  # a continuation line of the previous entry
            out.append(line)
            i += 1
            continue
        # an entry and its continuation lines
        block = [line]
        j = i + 1
        while j < len(lines) and (not lines[j].strip() and j + 1 < len(lines)
                                  and len(lines[j + 1]) - len(lines[j + 1].lstrip()) > entry_indent
                                  or lines[j].strip() and len(lines[j]) - len(lines[j].lstrip()) > entry_indent):
            block.append(lines[j])
            j += 1
        entry = _ENTRY.match(line.strip())
        names = [n.strip() for n in entry["names"].split(",")] if entry else []
        if entry is None:
            out.extend(block)
        elif len(names) > 1 and all(_IDENT.match(n) for n in names):
            for name in names:
                out.append(" " * entry_indent + f"{name}{entry['type'] or ''}:{entry['rest']}")
                out.extend(block[1:])
        elif all(_IDENT.match(n) for n in names):
            out.extend(block)
        else:  # "(others: see X)", "max_sequences, and the rest: as X": a note, not a parameter
            pending_notes.extend(b.strip() for b in block)
        i = j
    flush_notes()
    return "\n".join(out)
