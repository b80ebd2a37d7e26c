"""Command-line flags generated from a config dataclass, so `--help` cannot drift from the code.

One flag per field: `--{prefix}{field}` (underscores as dashes) unless renamed, its type from the field's type hint
(`bool` a `--x / --no-x` pair, `tuple[int, ...]` a comma-separated list), its choices from the config's `choices`
(a registry that grows is left to the config's own check, so its error is the one-line "unknown ..." with the
closest name), its help the field's docstring. An unset flag is None: the value of the preset (or file) the
command starts from is kept, the same rule as `ConfigDict.replace`. The parser records which flag sets which
field, so a config's "invalid field" error names the flag (`flag_message`).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from prefmoe.config_base import ConfigDict, field_docs, field_types
from prefmoe.errors import InvalidField, PrefMoEError

FLAGS_KEY = "config_flags"
"""The parser default that maps "Config.field" to the flag that sets it."""
NUMBER_METAVARS: dict[type, str] = {int: "N", float: "X"}


@dataclass(frozen=True)
class ConfigFlag:
    """The flag of one config field."""

    config: type[ConfigDict]
    field: str
    flag: str
    dest: str
    kind: type


def add_config_flags(parser: argparse._ActionsContainer, config: type[ConfigDict], *, skip: Iterable[str] = (),
                     prefix: str = "", rename: Mapping[str, str] | None = None,
                     metavar: Mapping[str, str] | None = None,
                     into: Mapping[str, argparse._ActionsContainer] | None = None, unset: Any = None,
                     shown: ConfigDict | None = None) -> list[ConfigFlag]:
    """Add a flag for every field of `config` but those in `skip` (and nested configs, which get their own call).

    `rename` maps a field to its flag name without dashes (`final_eval_episodes` -> `final-episodes`), `metavar`
    a field to its metavar (a number's is N or X otherwise), `into` a field to the group that holds its flag (a
    mutually exclusive one, say); `unset` is every flag's default (None, or argparse.SUPPRESS to leave unset
    flags out of the namespace), and `shown`, when given, is the config whose values the help gives as defaults.
    """
    rename, metavar, into = rename or {}, metavar or {}, into or {}
    docs, kinds, choices = field_docs(config), field_types(config), config.choices
    added = []
    for name, (kind, _optional) in kinds.items():
        if name in skip or (isinstance(kind, type) and issubclass(kind, ConfigDict)):
            continue
        flag = "--" + rename.get(name, (prefix + name).replace("_", "-"))
        dest = (prefix + name).replace("-", "_")
        text = docs.get(name, "")
        if shown is not None and getattr(shown, name) is not None:
            text = f"{text} (default {getattr(shown, name)})"
        options: dict[str, Any] = {"dest": dest, "default": unset, "help": text.replace("%", "%%")}
        if kind is bool:
            options["action"] = argparse.BooleanOptionalAction
        else:
            options["type"] = kind if kind in (int, float) else str  # a tuple is parsed by `flag_values`
            if name in choices and not callable(choices[name]):
                options["choices"] = tuple(choices[name])
            elif name in metavar or kind in NUMBER_METAVARS:
                options["metavar"] = metavar.get(name) or NUMBER_METAVARS[kind]
        into.get(name, parser).add_argument(flag, **options)
        added.append(ConfigFlag(config, name, flag, dest, kind))
    known = dict(parser.get_default(FLAGS_KEY) or {})
    known.update({f"{f.config.__name__}.{f.field}": f for f in added})
    parser.set_defaults(**{FLAGS_KEY: known})
    return added


def flag_values(args: argparse.Namespace, config: type[ConfigDict]) -> dict[str, Any]:
    """{field: value} of `config`'s flags given on the command line (unset ones left out), tuples parsed."""
    out = {}
    for flag in (getattr(args, FLAGS_KEY, None) or {}).values():
        if flag.config is not config or getattr(args, flag.dest, None) is None:
            continue
        value = getattr(args, flag.dest)
        out[flag.field] = _sizes(flag.flag, value) if flag.kind is tuple else value
    return out


def flag_message(args: argparse.Namespace, exc: InvalidField) -> str:
    """The error of an invalid config field, naming the flag that set it where the command has one."""
    flag = (getattr(args, FLAGS_KEY, None) or {}).get(f"{exc.config}.{exc.field}")
    return str(exc) if flag is None else exc.with_flag(flag.flag)


def _sizes(flag: str, text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise PrefMoEError(f"{flag} {text!r}: expected comma-separated positive sizes such as 64,64")
    return sizes
