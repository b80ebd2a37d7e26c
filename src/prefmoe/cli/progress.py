"""What a command shows while it runs: progress bars on a terminal only, lines otherwise, and how to resume.

A bar redraws itself with carriage returns; into a log file or a pipe that is kilobytes of half-lines, so bars go
to stderr only when stderr is a terminal. Lines (a stage starts, the update is compiled, an evaluation's score)
go out either way, written so that they do not cut a bar. On Ctrl-C a training command says, before `main`
reports the interrupt, that rerunning the same command resumes and from where.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from typing import IO, Any


def show_bars(quiet: bool) -> bool:
    """Progress bars on stderr: unless --quiet, and only on a terminal."""
    return not quiet and sys.stderr.isatty()


def say(message: str, file: IO[str] | None = None) -> None:
    """One line to `file` (default stderr), clearing and redrawing any bar around it."""
    from tqdm import tqdm

    tqdm.write(message, file=file or sys.stderr)


@contextlib.contextmanager
def resume_hint(where: Callable[[], str]) -> Iterator[None]:
    """On Ctrl-C: "interrupted; rerun the same command to resume from <where()>" on stderr, then re-raise."""
    try:
        yield
    except KeyboardInterrupt:
        try:
            text = where()
        except Exception:  # the folder is half-written: still say that rerunning resumes
            text = "its last checkpoint"
        say(f"interrupted; rerun the same command to resume from {text}")
        raise


class EpisodeProgress:
    """Progress of an evaluation: a start line, then a bar with ETA over the episodes on a terminal."""

    def __init__(self, label: str, quiet: bool) -> None:
        self.label, self.quiet = label, quiet
        self.bar: Any = None

    def start(self, episodes: int, task: Any) -> None:
        if self.quiet:
            return
        say(f"{self.label}: evaluating the policy mean on {task.name} over {episodes} episodes (fixed seeds)")
        if show_bars(False):
            from tqdm import tqdm

            self.bar = tqdm(total=episodes, desc="episodes", unit="ep", file=sys.stderr, leave=False)

    def episode(self, index: int, episode_return: float) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(ret=f"{episode_return:.1f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
