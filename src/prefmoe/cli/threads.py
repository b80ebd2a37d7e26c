"""torch's CPU threads in a command: a passive OpenMP wait policy by default, and `--threads N`.

torch's CPU build runs its ops on an OpenMP pool (libgomp here) of one thread per core, whose threads spin between
ops waiting for the next one. Where another process takes a core, every op of these small networks then waits for
a thread that the scheduler has parked behind that process, and a run slows by an order of magnitude: IQL's
update at the reference size, on 2 cores both busy with other jobs, ran at 5 updates/s with torch's defaults, at
35-46 with OMP_WAIT_POLICY=PASSIVE (threads that wait sleep instead, so the one core left runs the work) and at
30-76 with one thread. So a command keeps torch's thread count (one per core, the fastest on an idle machine) with
the passive policy. libgomp reads the variable once, when torch loads it: `main` sets it before any command imports
torch, and keeps a value the user set. A library user who wants it sets it before importing torch.
"""

from __future__ import annotations

from collections.abc import MutableMapping

from prefmoe.errors import PrefMoEError

THREAD_ENVIRONMENT = {"OMP_WAIT_POLICY": "PASSIVE"}
"""Set in the environment of every command unless the user set them."""

THREADS_HELP = ("torch CPU threads (default: one per core, waiting passively, so a core another job takes slows "
                "the run instead of stalling it)")


def default_thread_environment(environ: MutableMapping[str, str]) -> None:
    """Put THREAD_ENVIRONMENT into `environ` where the user has not set those variables."""
    for name, value in THREAD_ENVIRONMENT.items():
        environ.setdefault(name, value)


def set_threads(threads: int | None) -> None:
    """Apply a `--threads` value (None: keep torch's)."""
    if threads is None:
        return
    if threads < 1:
        raise PrefMoEError(f"--threads must be at least 1, got {threads}")
    import torch

    torch.set_num_threads(threads)
