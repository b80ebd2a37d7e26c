"""The dict round trip every config dataclass shares (run directories store configs as JSON), and config files."""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import math
import os
import sys
import textwrap
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar, Self

from prefmoe.atomic import JSON_ERRORS, json_problem, read_text
from prefmoe.errors import InvalidField, PrefMoEError, did_you_mean, unknown_name

SCALAR_TYPES: tuple[type, ...] = (int, float, str, bool)
"""The field types a config file or a generated flag may set."""


@functools.cache
def field_types(cls: type) -> dict[str, tuple[type, bool]]:
    """(type, may be None) of each field of config dataclass `cls`, from its resolved type hints: `int | None`
    gives (int, True), `tuple[int, ...]` (tuple, False), a nested config its class."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        args = typing.get_args(hint) if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union \
            else (hint,)
        kinds = [a for a in args if a is not type(None)]
        base = typing.get_origin(kinds[0]) or kinds[0]
        out[f.name] = (base, len(kinds) < len(args))
    return out


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring right below each field of config dataclass `cls` (and of its dataclass bases), read from the
    class's syntax tree: the attribute docstrings --help shows. A field without one is left out."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (a class made at run time)
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, after in zip(body, body[1:], strict=False):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                    and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The mapping a JSON (.json) or YAML (.yaml, .yml; needs PyYAML) config file holds; errors name the file."""
    path = Path(path)
    text = read_text(path, "a config file (.json, .yaml or .yml)")
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise PrefMoEError(f"{path}: a YAML config needs the pyyaml package (pip install pyyaml), or write it "
                               "as JSON") from None
        try:
            doc = yaml.safe_load(text)
        except (yaml.YAMLError, ValueError, RecursionError) as exc:  # ValueError: an impossible date, a huge int
            raise PrefMoEError(f"{path}: not valid YAML ({' '.join(str(exc).split())[:120]})") from None
    elif path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except JSON_ERRORS as exc:
            raise PrefMoEError(f"{path}: not valid JSON ({json_problem(exc)})") from None
    else:
        raise PrefMoEError(f"{path}: a config file is .json, .yaml or .yml")
    if not isinstance(doc, dict):
        raise PrefMoEError(f"{path}: expected a mapping of settings, got {type(doc).__name__}")
    return doc


class ConfigDict:
    """Mixin of every config dataclass (frozen, with a docstring under each field): checked on construction,
    `to_dict` / `from_dict` (unknown fields raise), `replace` with the "None means keep" rule, `from_preset`.

    A config says what a valid value is in two places, both run by `__post_init__`: `choices` (fields whose value
    is one of a set of names, given or read from a registry; the CLI lists them too) and `validate` (every other
    rule, through `require`). A field that may hold None until something fills it (a preset, the task) is checked
    only when it holds a value.
    """

    later_fields: ClassVar[dict[str, Any]] = {}
    """Fields added after a config's first release, with their defaults: `to_dict` leaves them out while they hold
    the default, so dicts (and the ids and run folders made from them) written before they existed stay valid."""
    choices: ClassVar[dict[str, Iterable[str] | Callable[[], Iterable[str]]]] = {}
    """Fields whose value must be one of these names (a callable is asked each time: a registry that grows)."""
    unknown_field_noun: ClassVar[str] = "field"
    """How `from_dict`'s error names an unknown key ("unknown field(s) x")."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            self.require(not (isinstance(value, float) and not math.isfinite(value)), f.name, "a finite number")
        for name, names in self.field_choices().items():
            value = getattr(self, name)
            if value is not None and value not in names:
                raise unknown_name(name, value, names)
        self.validate()

    def validate(self) -> None:
        """Raise PrefMoEError (through `require`) unless the values are valid; called on construction."""

    def require(self, ok: bool, name: str, rule: str) -> None:
        """Raise PrefMoEError "Config: invalid name = value (name must be rule)" unless `ok`."""
        if not ok:
            raise InvalidField(type(self).__name__, name, getattr(self, name), rule)

    @classmethod
    def field_choices(cls) -> dict[str, list[str]]:
        """The allowed names of each field in `choices`, registries asked now."""
        return {name: list(names() if callable(names) else names) for name, names in cls.choices.items()}

    @classmethod
    def field_doc(cls, name: str) -> str:
        """The docstring of field `name` ("" where it has none): its --help text."""
        return field_docs(cls).get(name, "")

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)  # type: ignore[call-overload]
        for name, default in self.later_fields.items():
            if values[name] == default:
                del values[name]
        return values

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Self:
        """The config of a `to_dict` (or JSON) mapping: nested configs and tuples rebuilt, fields left out get their
        defaults, unknown keys raise PrefMoEError, and so does a value of another type than its field's (a spec's
        or `--set`'s `"task": 5`), as InvalidField. Values are not converted: an int stays an int in a float field,
        as it is in the cell ids made from it."""
        kinds = field_types(cls)
        unknown = sorted(set(values) - set(kinds))
        if unknown:
            raise PrefMoEError(f"{cls.__name__}: unknown {cls.unknown_field_noun}(s) {', '.join(unknown)}")
        wrong = cls.wrong_type(values)
        if wrong is not None:
            raise wrong
        out = dict(values)
        for name, value in values.items():
            kind = kinds[name][0]
            if isinstance(value, Mapping) and isinstance(kind, type) and issubclass(kind, ConfigDict):
                out[name] = kind.from_dict(value)
            elif kind is tuple and isinstance(value, list):
                out[name] = tuple(value)
        return cls(**out)

    @classmethod
    def wrong_type(cls, values: Mapping[str, Any]) -> InvalidField | None:
        """The error for the first scalar field of `values` whose value is of another type than the field's (an
        int counts as a float), or None; keys that are not fields are not looked at."""
        kinds = field_types(cls)
        for name, value in values.items():
            kind, optional = kinds.get(name, (None, True))
            if kind in SCALAR_TYPES and not _fits(value, kind, optional):
                return InvalidField(cls.__name__, name, value, f"{_TYPE_NAMES[kind]}{' or null' if optional else ''}")
        return None

    @classmethod
    def from_preset(cls, presets: Mapping[str, Self], name: str, what: str = "preset", **overrides: Any) -> Self:
        """Preset `name` of `presets` with `overrides`, where None means the preset's value: the one preset lookup
        (an unknown name raises PrefMoEError with the closest and the choices)."""
        if name not in presets:
            raise unknown_name(what, name, presets)
        return presets[name].replace(**overrides)

    @classmethod
    def values_from_file(cls, path: str | os.PathLike[str]) -> dict[str, Any]:
        """The settings of a config file, checked against this config's fields: an unknown key (with the closest
        field) or a value of the wrong type is a PrefMoEError naming the file."""
        values = read_config_file(path)
        kinds = field_types(cls)
        for key, value in values.items():
            if key not in kinds:
                raise PrefMoEError(f"{path}: unknown key {key!r}{did_you_mean(str(key), kinds)} (the keys are "
                                   f"{cls.__name__}'s fields: {', '.join(kinds)})")
            base, optional = kinds[key]
            if not _fits(value, base, optional):
                raise PrefMoEError(f"{path}: {key} must be {base.__name__}{' or null' if optional else ''}, "
                                   f"got {value!r}")
            if base is float and isinstance(value, int) and abs(value) > sys.float_info.max:
                raise PrefMoEError(f"{path}: {key} must be a finite number, got an integer too large for a float")
        return {k: float(v) if kinds[k][0] is float and v is not None else v for k, v in values.items()}

    def replace(self, **overrides: Any) -> Self:
        """A copy with the non-None overrides applied; unknown names raise PrefMoEError."""
        return self.from_dict({**self.to_dict(), **{k: v for k, v in overrides.items() if v is not None}})


_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _fits(value: Any, base: type, optional: bool) -> bool:
    if value is None:
        return optional
    if isinstance(value, bool):
        return base is bool
    return isinstance(value, base) or (base is float and isinstance(value, int))
