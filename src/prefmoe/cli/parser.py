"""The argparse parser every command is built with: errors come from the subcommand that was typed, with a hint.

argparse hands the arguments a subcommand does not know up to the top-level parser, which then prints the
top-level usage; here the subcommand's own parser reports them with its usage, and an unknown flag or an invalid
choice names the closest known one (`--epocs` -> `--epochs`). Subparsers inherit the class (`add_subparsers` makes
parsers of the parent's type), so building the top-level parser with it is enough.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any

from prefmoe.errors import did_you_mean


class CLIParser(argparse.ArgumentParser):
    """`populate`, when given, adds the parser's arguments the first time it parses or prints help: a command whose
    flags come from configs in heavy modules (torch, the simulators) costs nothing to the commands beside it."""

    def __init__(self, *args: Any, populate: Callable[[argparse.ArgumentParser], None] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._populate = populate

    def _ready(self) -> None:
        if self._populate is not None:
            populate, self._populate = self._populate, None
            populate(self)

    def format_usage(self) -> str:
        self._ready()
        return super().format_usage()

    def format_help(self) -> str:
        self._ready()
        return super().format_help()

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
                         ) -> tuple[argparse.Namespace, list[str]]:
        self._ready()
        if self._subparsers is None and args is not None:  # a leaf command: its unknown flags come first
            unknown = [a for a in self._long_options(args) if not self._known(a)]
            if unknown:
                self.error(f"unrecognized arguments: {' '.join(unknown)}{self._flag_hint(unknown)}")
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}{self._flag_hint(extras)}")
        return namespace, extras

    @staticmethod
    def _long_options(args: Sequence[str]) -> list[str]:
        """The `--name` tokens before a `--` separator, without their `=value`."""
        names = []
        for a in args:
            if a == "--":
                break
            if a.startswith("--"):
                names.append(a.split("=", 1)[0])
        return names

    def _flags(self) -> list[str]:
        return [s for action in self._actions for s in action.option_strings]

    def _known(self, name: str) -> bool:
        """A flag of this parser, or an abbreviation argparse accepts."""
        flags = self._flags()
        return name in flags or (self.allow_abbrev and any(f.startswith(name) for f in flags))

    def _flag_hint(self, extras: list[str]) -> str:
        for extra in extras:
            if extra.startswith("--"):
                hint = did_you_mean(extra.split("=", 1)[0], self._flags())
                if hint:
                    return hint
        return ""

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as err:
            hint = did_you_mean(str(value), map(str, action.choices or ()))
            raise argparse.ArgumentError(action, f"{err.message}{hint}") from None
