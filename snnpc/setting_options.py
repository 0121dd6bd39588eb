"""Command-line options generated from a settings dataclass: one place per setting.

A field of a settings dataclass becomes an option of a subcommand by its metadata,
``field(default=..., metadata=option("what it sets", ...))``: `add_setting_arguments` adds one
argparse option per such field (its flag, help, choices and type from the metadata and the
field; the help ends with the field's default, and the quick run's where it differs), and
`setting_overrides` reads back the options the user gave, by field name, for
``Settings(**overrides)``. An option left out leaves the field at its default.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

_KEY = "cli"
#: What a `parse` returns for "set the field to None" (None itself means "not given").
NONE = object()
# The field annotations (strings, under ``from __future__ import annotations``) that give an
# option its type without being told.
_TYPES: dict[str, Callable[[str], Any]] = {"int": int, "float": float, "str": str}


def option(help: str, flag: str | None = None, *, choices: Sequence[Any] | None = None,
           parse: Callable[[str], Any] | None = None, many: bool = False,
           metavar: str | None = None) -> dict[str, Any]:
    """A settings field's metadata that makes it a command-line option.

    Args:
        help: what the setting sets (the default is appended).
        flag: the option's flag; default ``--`` and the field's name with dashes.
        choices: the values it takes.
        parse: turns the option's text into the field's value, or `NONE` to set it to None
            (default: by the field's type, ``int``, ``float`` or ``str``; a ``bool`` field is
            a ``--x/--no-x`` pair); raises ``argparse.ArgumentTypeError`` on bad text.
        many: the option takes one or more values (a tuple field).
        metavar: the value's name in the help.

    Returns:
        ``{"cli": {...}}``, for ``dataclasses.field(metadata=...)``.
    """
    return {_KEY: {"help": help, "flag": flag, "choices": choices, "parse": parse,
                   "many": many, "metavar": metavar}}


def _type_name(f: dataclasses.Field[Any]) -> str:
    """The field's type as written (``"int"``, ``"float | None"``, ...): a string or a class."""
    return f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        return " ".join(map(str, value))
    return "none" if value is None else str(value)


def _option_fields(settings_class: type, names: Iterable[str] | None
                   ) -> list[dataclasses.Field[Any]]:
    fields = [f for f in dataclasses.fields(settings_class) if _KEY in f.metadata]
    if names is None:
        return fields
    wanted = list(names)
    known = {f.name: f for f in fields}
    missing = [n for n in wanted if n not in known]
    if missing:
        raise KeyError(f"{settings_class.__name__} has no option for {missing[0]!r}")
    return [known[n] for n in wanted]


def add_setting_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup,
                          settings_class: type,
                          names: Iterable[str] | None = None,
                          quick: Mapping[str, Any] | None = None) -> None:
    """Add one option per optioned field of ``settings_class`` (or of those ``names``).

    Args:
        parser: the subcommand's parser, or a group of its options.
        settings_class: a dataclass whose fields carry `option` metadata.
        names: the fields to add, in this order (default: every optioned field, in the
            class's order).
        quick: the quick run's values (shown in the help where they differ).
    """
    for f in _option_fields(settings_class, names):
        spec = f.metadata[_KEY]
        default = f.default
        shown = _shown(default)
        if quick and f.name in quick and quick[f.name] != default:
            shown += f"; --quick: {_shown(quick[f.name])}"
        kwargs: dict[str, Any] = {"dest": f.name, "default": None,
                                  "help": f"{spec['help']} ({shown})"}
        if _type_name(f) == "bool":
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            if spec["parse"] is not None:
                kwargs["type"] = spec["parse"]
            elif not spec["many"]:
                kwargs["type"] = _TYPES[_type_name(f).split(" |")[0]]
            if spec["many"]:
                kwargs["nargs"] = "+"
            for key in ("choices", "metavar"):
                if spec[key] is not None:
                    kwargs[key] = spec[key]
        flag = spec["flag"] or "--" + f.name.replace("_", "-")
        if _type_name(f) != "bool" and "metavar" not in kwargs and "choices" not in kwargs:
            kwargs["metavar"] = flag.lstrip("-").replace("-", "_").upper()
        parser.add_argument(flag, **kwargs)


def setting_overrides(args: argparse.Namespace, settings_class: type,
                      names: Iterable[str] | None = None) -> dict[str, Any]:
    """The settings the user gave among the options `add_setting_arguments` added.

    Returns:
        Field name -> value (a tuple for a many-valued option), for the options given.
    """
    overrides: dict[str, Any] = {}
    for f in _option_fields(settings_class, names):
        value = getattr(args, f.name, None)
        if value is NONE:
            overrides[f.name] = None
        elif value is not None:
            overrides[f.name] = tuple(value) if f.metadata[_KEY]["many"] else value
    return overrides


__all__ = ["NONE", "add_setting_arguments", "option", "setting_overrides"]
