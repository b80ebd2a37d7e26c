"""ResultDict: a run's JSON-ready result, a plain dict to code and to `json`, with a one-line repr.

`train_policy`, `evaluate_run` and `run_pipeline` return what they write to result.json. As plain dicts, a
notebook shows every episode's return, length and seed; these subclasses show their headline and their keys.
"""

from __future__ import annotations

from typing import Any


class ResultDict(dict[str, Any]):
    def headline(self) -> str:
        """The result in a few words (each subclass's)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        try:
            head = self.headline()
        except (KeyError, TypeError, ValueError, IndexError):
            head = "incomplete"
        return f"{type(self).__name__}({head}; keys {', '.join(self)})"

    def _repr_pretty_(self, printer: Any, cycle: bool) -> None:
        """IPython's display (it would otherwise print the dict item by item)."""
        printer.text(repr(self))
