"""One config style: typed dataclasses whose fields carry their flag, the CLI derived from them.

A recipe's options are a dataclass; a field that is also a command-line option is declared with
:func:`option`, which keeps, beside the default, everything its flag needs: the help text, the
check of its values (:func:`count`, :func:`number`, :func:`widths`, ...), its choices, metavar and
flag name where it differs from the field's. Adding an option to a command is that one line:

    @dataclass
    class MyConfig:
        mode: str = option("fast", choices=("fast", "slow"), help="how to run (default {default})")

:func:`add_config_arguments` adds the flags of a config class to an ``argparse`` parser and
:func:`config_from_args` builds the config from the parsed flags and a ``--config`` JSON file:
the flags given override the file, which overrides the field defaults, the same way for every
command. A value goes through the same check wherever it comes from (a flag, a file,
:func:`config_from_dict` or :func:`check_config` in Python; a config built directly, ``MyConfig(...)``,
is checked only by what its class and its recipe check), and a bad one is a one-line
:class:`~torchrl_stl.errors.OptionError` that names the field (``mode must be one of fast, slow,
got 'quick'``; from a flag argparse names the flag: ``argument --mode: must be one of ...``). Fields
declared without :func:`option` are config-file and Python settings only, taken as given;
``option(..., cli=False)`` is a checked field without a flag. Checks that need several fields
stay in the recipes.

This module uses only the standard library and :mod:`torchrl_stl.errors` (the command line's
``--help`` stays fast).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from .errors import OptionError, one_line

__all__ = ["option", "Option", "option_of", "count", "integer", "number", "widths", "one_of", "comma_list",
           "boolean", "check_value", "check_config", "config_from_dict", "read_config_file",
           "add_config_arguments", "config_from_args", "flag_name"]

_KEY = "torchrl_stl.option"


@dataclass(frozen=True)
class Option:
    """What a config field's flag needs (see :func:`option`)."""

    help: str | Callable[[], str] | tuple | None = None
    parse: Callable[[Any], Any] | None = None
    choices: Sequence | Callable[[], Sequence] | None = None
    metavar: str | None = None
    flag: str | tuple | None = None
    cli: bool = True


def option(default: Any = MISSING, *, default_factory: Callable[[], Any] | Any = MISSING,
           help: str | Callable[[], str] | tuple | None = None, parse: Callable[[Any], Any] | None = None,
           choices: Sequence | Callable[[], Sequence] | None = None, metavar: str | None = None,
           flag: str | tuple | None = None, cli: bool = True) -> Any:
    """A dataclass field that is a command-line option (``dataclasses.field`` with its flag's metadata).

    Args:
        default: the field's default.
        default_factory: or a factory of it (lists, dicts).
        help: the flag's help text (``{default}`` is replaced by the field's default), or a callable
            that returns it when the parser is built (texts that list registered names). A field
            with a pair of flags takes a pair of texts.
        parse: the check of a value: called with a flag's text or a value from a file or Python,
            returns the value (e.g. :func:`count`), raises ``ValueError`` with a message that
            follows the field's name (``"must be one of ..."``). Default: from the field's type
            (``int``, ``float``, ``str``, ``bool``; any other type is taken as given).
        choices: the values allowed (or a callable that returns them when checked).
        metavar: the flag's metavar (default: argparse's, the choices in braces where there are some).
        flag: the flag's name where it is not ``--`` and the field's name with dashes (e.g.
            ``"--env"`` for ``env_name``; a bool field whose default is true gets its negation,
            ``--no-`` and its name, by default), a pair ``(on, off)`` of exclusive flags for a bool field, or the
            field's name without dashes for a positional argument.
        cli: ``False``: a checked field with no flag (set in a config file or in Python).

    Returns:
        The ``dataclasses.field``.
    """
    meta = {_KEY: Option(help=help, parse=parse, choices=choices, metavar=metavar, flag=flag, cli=cli)}
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def option_of(f: dataclasses.Field) -> Option | None:
    """The :class:`Option` of a dataclass field (``None``: a field declared without :func:`option`)."""
    return f.metadata.get(_KEY)


# ----- checks ---------------------------------------------------------------------------------------
def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def integer(value):
    """A check: an integer (a flag's text is parsed)."""
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            raise ValueError(f"must be an integer, got {value!r}") from None
    if not _is_int(value):
        raise ValueError(f"must be an integer, got {value!r}")
    return value


def count(minimum: int = 1, maximum: int | None = None) -> Callable[[Any], int]:
    """A check: an integer in ``[minimum, maximum]``."""

    def check(value) -> int:
        value = integer(value)
        if value < minimum or (maximum is not None and value > maximum):
            bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
            raise ValueError(f"must be {bound}, got {value}")
        return value

    return check


def number(low: float | None = None, high: float | None = None, *, open_low: bool = False,
           open_high: bool = False) -> Callable[[Any], float]:
    """A check: a finite number within the given bounds (closed unless ``open_*``)."""

    def check(value) -> float:
        shown = value  # the messages show what was given (a flag's text as typed)
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise ValueError(f"must be a number, got {value!r}") from None
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"must be a number, got {value!r}")
        bad = not math.isfinite(value)
        bad |= low is not None and (value <= low if open_low else value < low)
        bad |= high is not None and (value >= high if open_high else value > high)
        if bad:
            lo = "-inf" if low is None else f"{low:g}"
            hi = "inf" if high is None else f"{high:g}"
            raise ValueError(f"must be in {'(' if open_low else '['}{lo}, {hi}{')' if open_high else ']'}, got {shown}")
        return value

    return check


def widths(value) -> tuple:
    """A check: layer widths, positive integers (a flag's text: comma-separated widths)."""
    if isinstance(value, str):
        try:
            value = tuple(int(w) for w in value.split(","))
        except ValueError:
            raise ValueError(f"must be comma-separated integers, e.g. 256,256, got {value!r}") from None
    if not isinstance(value, (list, tuple)) or not all(_is_int(w) for w in value):
        raise ValueError(f"must be a list of integers, e.g. [256, 256], got {value!r}")
    bad = [w for w in value if not 1 <= w <= 100_000]
    if bad:
        raise ValueError(f"must hold widths in [1, 100000], got {bad[0]}")
    return tuple(value)


def comma_list(value) -> list:
    """A check: a list of names (a flag's text: comma-separated)."""
    if isinstance(value, str):
        return value.split(",")
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"must be a list of names, got {value!r}")
    return list(value)


def boolean(value) -> bool:
    """A check: ``true`` or ``false``."""
    if not isinstance(value, bool):
        raise ValueError(f"must be true or false, got {value!r}")
    return value


def _text(value) -> str:
    if not isinstance(value, str):
        raise ValueError(f"must be a string, got {value!r}")
    return value


def one_of(choices: Sequence | Callable[[], Sequence]) -> Callable[[Any], Any]:
    """A check: one of ``choices`` (or of what the callable returns at the check)."""

    def check(value):
        allowed = list(choices() if callable(choices) else choices)
        if value not in allowed:
            raise ValueError(f"must be one of {', '.join(map(str, allowed))}, got {value!r}")
        return value

    return check


_TYPES = {"int": integer, "float": number(), "str": _text, "bool": boolean}


def _check_of(f: dataclasses.Field) -> Callable[[Any], Any] | None:
    """The check of field ``f``: its ``parse``, else from its type, then its choices."""
    opt = option_of(f)
    parse = opt.parse if opt else None
    if parse is None and opt is not None:
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        parse = _TYPES.get(kind.replace(" ", "").removesuffix("|None"))
    if opt is None or opt.choices is None:
        return parse
    pick = one_of(opt.choices)
    return pick if parse is None else (lambda value: pick(parse(value)))


def _default(f: dataclasses.Field):
    return f.default_factory() if f.default_factory is not MISSING else f.default


def check_value(cls, name: str, value):
    """A value of field ``name`` of config class ``cls`` through the field's check.

    Args:
        cls: the config dataclass.
        name: the field.
        value: a flag's text, a value from a JSON file, or a Python value.

    Returns:
        The checked value (a list becomes a tuple where the default is a tuple).

    Raises:
        OptionError: an unknown field, or a value the check refuses (one line naming the field).
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise OptionError(f"unknown {cls.__name__} options {[name]}; known: {sorted(fields)}")
    f = fields[name]
    if value is None and f.default is None:
        return None
    check = _check_of(f)
    if check is not None:
        try:
            value = check(value)
        except (ValueError, TypeError) as e:
            raise OptionError(f"{name} {one_line(e)}") from None
    if isinstance(value, list) and isinstance(f.default, tuple):
        value = tuple(value)
    return value


def check_config(cfg) -> None:
    """Runs every field of the config ``cfg`` through its check (:func:`check_value`).

    Raises:
        OptionError: the first field whose value is refused.
    """
    for f in dataclasses.fields(cfg):
        check_value(type(cfg), f.name, getattr(cfg, f.name))


def config_from_dict(cls, data: Mapping[str, Any], *, source: str | None = None):
    """The config ``cls`` from a mapping of some of its fields, each checked (:func:`check_value`).

    Args:
        cls: the config dataclass.
        data: field values (the others keep their defaults).
        source: what the values came from, prefixed to the messages (e.g. ``"--config c.json"``).

    Returns:
        The config.

    Raises:
        OptionError: unknown fields (the message lists the known ones), a value a field's check
            refuses, or what the class refuses when it is built (a ``ValueError`` or ``TypeError``).
    """
    return _build(cls, _checked(cls, data, source), source)


def _checked(cls, data: Mapping[str, Any], source: str | None) -> dict:
    """``data``'s values through their fields' checks; the messages prefixed with ``source``."""
    prefix = f"{one_line(source)}: " if source else ""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise OptionError(f"{prefix}unknown {cls.__name__} options {unknown}; known: {sorted(known)}")
    try:
        return {name: check_value(cls, name, value) for name, value in data.items()}
    except OptionError as e:
        raise OptionError(f"{prefix}{e}") from None


def _build(cls, values: dict, source: str | None):
    """``cls(**values)``; what the class refuses as a one-line :class:`OptionError`."""
    try:
        return cls(**values)
    except OptionError as e:
        raise OptionError(f"{one_line(source)}: {e}" if source else str(e)) from None
    except (ValueError, TypeError) as e:
        raise OptionError(f"{one_line(source)}: {one_line(e)}" if source else one_line(e)) from None


def read_config_file(path: str | Path | None, cls=None) -> dict:
    """The JSON object in a ``--config`` file (``{}`` without one).

    Args:
        path: the file, or ``None``.
        cls: the config class the file holds fields of (for the messages).

    Raises:
        OptionError: the file cannot be read, is not valid JSON, or holds no JSON object.
    """
    if not path:
        return {}
    label = f"--config {one_line(path)}"
    what = f" of {cls.__name__} fields" if cls is not None else ""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise OptionError(f"{label}: not a JSON config (not UTF-8 text)") from None
    except json.JSONDecodeError as e:
        raise OptionError(f"{label}: not valid JSON ({e})") from None
    except OSError as e:
        raise OptionError(f"{label}: cannot read ({one_line(e.strerror or e)})") from None
    if not isinstance(data, dict):
        raise OptionError(f"{label}: expected a JSON object{what}, got {type(data).__name__}")
    return data


# ----- the parser -----------------------------------------------------------------------------------
def flag_name(f: dataclasses.Field) -> str | tuple:
    """The flag of field ``f`` (a pair for a bool field with an on and an off flag)."""
    opt = option_of(f)
    if opt is not None and opt.flag:
        return opt.flag
    negated = f.type in ("bool", bool) and f.default is True  # a flag that turns it off
    return ("--no-" if negated else "--") + f.name.replace("_", "-")


def _cli_fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if (opt := option_of(f)) is not None and opt.cli]


def _argparse_type(check: Callable[[Any], Any]) -> Callable[[str], Any]:
    """``check`` as an argparse type (its message kept: ``argument --x: must be ...``)."""

    def parse(text: str):
        try:
            return check(text)
        except (ValueError, TypeError) as e:
            raise argparse.ArgumentTypeError(one_line(e)) from None

    parse.__name__ = getattr(check, "__name__", "value")
    return parse


def _help(text, default):
    text = text() if callable(text) else text
    return text.replace("{default}", str(default)) if isinstance(text, str) else text


def add_config_arguments(parser, cls, *, skip: Iterable[str] = ()) -> list[str]:
    """Adds a flag to ``parser`` for each field of ``cls`` declared with :func:`option` (not ``cli=False``).

    A flag that is not given parses to ``None`` (:func:`config_from_args` then keeps the file's
    value or the default); a flag the parser has already (another config's field of the same
    name) is not added again.

    Args:
        parser: an ``argparse`` parser (or group).
        cls: the config dataclass.
        skip: fields to leave out (options the command sets itself).

    Returns:
        The names of the fields that got a flag.
    """
    skip, added = set(skip), []
    existing = getattr(parser, "_option_string_actions", {})
    for f in _cli_fields(cls):
        opt, name = option_of(f), flag_name(f)
        first = name[0] if isinstance(name, tuple) else name
        if f.name in skip or first in existing:
            continue
        default = _default(f)
        helps = opt.help if isinstance(opt.help, tuple) else (opt.help,)
        if isinstance(name, tuple):  # (on, off) of a bool field
            loop = parser.add_mutually_exclusive_group()
            loop.add_argument(name[0], dest=f.name, action="store_true", default=None, help=_help(helps[0], default))
            loop.add_argument(name[1], dest=f.name, action="store_false", default=None,
                              help=_help(helps[-1], default))
        elif f.type in ("bool", bool):
            parser.add_argument(name, dest=f.name, action="store_false" if default else "store_true", default=None,
                                help=_help(helps[0], default))
        else:
            check, metavar = _check_of(f), opt.metavar
            kwargs = {"type": _argparse_type(check)} if check is not None else {}
            if opt.choices is not None:  # checked by the type already; argparse shows them in the usage
                kwargs["choices"] = list(opt.choices() if callable(opt.choices) else opt.choices)
            if not name.startswith("-"):  # a positional argument (its name is the field's)
                parser.add_argument(f.name, metavar=metavar, help=_help(helps[0], default), **kwargs)
            else:
                parser.add_argument(name, dest=f.name, default=None, metavar=metavar, help=_help(helps[0], default),
                                    **kwargs)
        added.append(f.name)
    return added


def config_from_args(cls, args, config_file: str | Path | None = None, *, base: Mapping[str, Any] | None = None,
                     **fixed):
    """The config ``cls`` from parsed flags (:func:`add_config_arguments`) and a ``--config`` file.

    The layers, each over the one before: the field defaults, ``base`` (e.g. the settings a
    resumed run recorded), the file, the flags given (not ``None``), then ``fixed``.

    Args:
        cls: the config dataclass.
        args: the ``argparse`` namespace.
        config_file: a JSON object of ``cls`` fields, or ``None``.
        base: field values under the file's.
        fixed: field values the command sets itself (over the flags).

    Returns:
        The config.

    Raises:
        OptionError: the file cannot be read, an unknown field in it, a value a check refuses, or
            what the class refuses (one line; about the file: prefixed ``--config PATH:``).
    """
    source = f"--config {one_line(config_file)}" if config_file else None
    data = {name: check_value(cls, name, value) for name, value in (base or {}).items()}
    from_file = read_config_file(config_file, cls)
    data.update(_checked(cls, from_file, source))
    data.update({f.name: check_value(cls, f.name, getattr(args, f.name)) for f in _cli_fields(cls)
                 if getattr(args, f.name, None) is not None})
    data.update(_checked(cls, fixed, None))
    return _build(cls, data, source)
