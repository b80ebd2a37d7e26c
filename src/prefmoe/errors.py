"""The one exception type for errors a user can cause, and the "did you mean" of an unknown name."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class PrefMoEError(Exception):
    """Bad input a user can fix: a missing or corrupt file, a wrong shape, an unknown name.

    The message names the file (or the value) and the problem in one line; the CLI prints it to stderr and
    exits with code 2.
    """


class InvalidField(PrefMoEError):
    """A config field holds a value its config refuses: "Config: invalid field = value (field must be rule)".

    The CLI names the flag that set the field instead (`with_flag`)."""

    def __init__(self, config: str, field: str, value: object, rule: str) -> None:
        self.config, self.field, self.value, self.rule = config, field, value, rule
        super().__init__(f"{config}: invalid {field} = {value!r} ({field} must be {rule})")

    def with_flag(self, flag: str) -> str:
        return f"{self.config}: invalid {self.field} = {self.value!r} ({flag} must be {self.rule})"


class OutputsStale(PrefMoEError):
    """A file that reads back intact but was made from other inputs than the ones it is now asked to go with (a
    pool built for another dataset, a relabeled dataset of another reward model or of other weights): the pipeline
    sets it aside as `<name>.stale`, not `.corrupt`, and makes it again."""


def close_matches(name: str, choices: Iterable[str], n: int = 3, cutoff: float = 0.6) -> list[str]:
    """The choices closest to `name` (difflib's ratio, best first; none below `cutoff`)."""
    return difflib.get_close_matches(name, list(choices), n=n, cutoff=cutoff)


def did_you_mean(name: str, choices: Iterable[str], n: int = 1, cutoff: float = 0.6) -> str:
    """The hint "; did you mean 'x'?" for an unknown `name`, or "" when nothing is close."""
    close = close_matches(name, choices, n=n, cutoff=cutoff)
    return f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""


def unknown_name(what: str, name: str, choices: Iterable[str], listing: str | None = None) -> PrefMoEError:
    """PrefMoEError "unknown <what> 'name'; did you mean 'x'? (choose from a, b, c)"; `listing` replaces the
    "choose from" part (a long registry names the command that lists it instead)."""
    choices = list(choices)
    tail = listing if listing is not None else f"choose from {', '.join(choices)}"
    return PrefMoEError(f"unknown {what} {name!r}{did_you_mean(name, choices)} ({tail})")


def first_line(exc: BaseException) -> str:
    """An exception's first message line (at most 160 characters), or its type's name when it has no message."""
    return str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
