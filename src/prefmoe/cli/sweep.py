"""`prefmoe bench SPEC`: run an experiment spec (a packaged name or a JSON file) as a resumable sweep.

`prefmoe bench` is shared with `prefmoe bench speed` (src/prefmoe/cli/bench.py). Two ways in: a `bench` command
that takes its first word as a target hands any target other than `speed` to `run_spec_command(target, rest)`
(spec names and spec paths alike); a `bench` built on subparsers calls `register_spec_runner(bench_sub)`, which
adds `prefmoe bench <packaged spec>` and `prefmoe bench spec PATH`.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from prefmoe.data.locate import DataLocator
    from prefmoe.experiments.spec import Cell
    from prefmoe.experiments.sweep import SweepLayout

DESCRIPTION = ("Run every cell of an experiment spec into one folder: results/<cell>.json per finished run (skipped "
               "on a rerun), failures/ and missing/ with their reasons. SPEC is a packaged spec (table1, experts, "
               "noise, annotators) or a path to a JSON spec file.")


def build_spec_parser(prog: str = "prefmoe bench SPEC") -> argparse.ArgumentParser:
    """The parser of everything after `prefmoe bench SPEC`."""
    p = argparse.ArgumentParser(prog=prog, description=DESCRIPTION)
    add_spec_arguments(p)
    return p


def register_spec_runner(bench_sub: argparse._SubParsersAction) -> None:
    """Add one `prefmoe bench <name>` subcommand per packaged spec and `prefmoe bench spec PATH` for spec files,
    for a `bench` command built on subparsers (each sets `func`)."""
    from prefmoe.experiments.spec import spec_names

    for name in spec_names():
        sp = bench_sub.add_parser(name, help=f"run the packaged `{name}` experiment spec as a resumable sweep",
                                  description=DESCRIPTION)
        add_spec_arguments(sp)
        sp.set_defaults(func=lambda args, name=name: run_spec(name, args))
    sp = bench_sub.add_parser("spec", help="run an experiment spec file (JSON) as a resumable sweep",
                              description=DESCRIPTION)
    sp.add_argument("path", help="the spec file (or a packaged spec name)")
    add_spec_arguments(sp)
    sp.set_defaults(func=lambda args: run_spec(args.path, args))


def add_spec_arguments(p: argparse.ArgumentParser) -> None:
    """The sweep options, on a standalone parser or on a `bench` subcommand."""
    from prefmoe.experiments.pipeline import PipelineConfig

    choices = PipelineConfig.field_choices()
    p.add_argument("--preset", default="cpu", choices=choices["preset"], help="budget of every cell (default cpu)")
    p.add_argument("--out", required=True, help="sweep folder (rerunning with the same folder and no --tasks, "
                   "--models or --seeds resumes exactly the cells it holds or earlier calls asked for)")
    p.add_argument("--backend", default="local", choices=("local", "ray"), help="run cells here one at a time, "
                   "or as Ray tasks (default local)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--tasks", nargs="+", default=None, help="keep only these tasks of the spec (default: the "
                   "tasks of the cells --out holds or earlier calls asked for, else all the spec's)")
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="run these seeds instead of the spec's "
                   "(default: as --tasks)")
    p.add_argument("--models", nargs="+", default=None, help="keep only these models of the spec (default: as "
                   "--tasks)")
    p.add_argument("--stage", default=None, choices=choices["stage"], help="`reward`: stop every cell after the "
                   "reward model's metrics (default: the spec's, else all)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per cell, part of every cell's config "
                   "(and its Ray CPU request; default 1)")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (default: cuda where torch sees a GPU); "
                   "resolved before cell ids are made, since CPU and GPU runs give different numbers")
    p.add_argument("--gpus-per-cell", type=float, default=None, help="Ray GPU request per cell (default 1 for "
                   "cells on cuda, else 0)")
    p.add_argument("--set", dest="assignments", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a PipelineConfig field in every cell, e.g. --set pairs=500 (repeatable)")
    p.add_argument("--reuse", nargs="+", default=[], metavar="FOLDER", help="other sweep folders whose finished "
                   "cells this sweep shares (same cell id = same run): their records are copied here instead of "
                   "running the cells again, e.g. Table 1's oracle, zero and BC from the headroom sweep")
    p.add_argument("--until", default=None, metavar="TIME", help="start a cell only if its estimate (as --list "
                   "gives it) ends by TIME: HH:MM today or an ISO date and time (2026-12-25T12:30), local time "
                   "unless it names an offset; cells that would end later are deferred to a later call")
    p.add_argument("--list", action="store_true", help="print the resolved cells and their state; run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar; one line per finished cell")


RUNS_AGAIN = ("todo", "stale", "failed")  # cell states a run of the sweep would (re)run


def print_listing(cells: list[Cell], layout: SweepLayout, locator: DataLocator, reuse: Sequence[str]) -> None:
    """One line per cell on stdout: its state (`sweep.cell_state`, or `reuse` where a --reuse folder holds its
    record), id, distinguishing settings and, for a cell to run, its estimated time; the total on stderr
    (experiments.cost)."""
    from prefmoe.experiments.cost import cell_cost, hours
    from prefmoe.experiments.spec import reward_id
    from prefmoe.experiments.sweep import cell_state, reusable_record, stage_times
    from prefmoe.experiments.sweep_data import cell_labels

    labels = cell_labels(cells)
    times = stage_times([layout.root, *reuse])
    counted: set[str] = set()  # reward models already in some cell's estimate
    left, unknown, borrowed, running, total = 0, 0, 0, 0, 0.0
    for cell in cells:
        state, estimate = cell_state(layout, cell, locator), ""
        running += state == "running"
        if state in RUNS_AGAIN and reuse and reusable_record(cell, reuse, locator) is not None:
            state = "reuse"
        if state in RUNS_AGAIN:
            rid = reward_id(cell.config)
            pending = rid not in counted and not layout.reward_trained(rid)
            counted.add(rid)
            cost = cell_cost(cell.config, times, pending)
            left, total = left + 1, total + cost.seconds
            unknown += bool(cost.unknown)
            borrowed += bool(cost.borrowed)
            estimate = "  " + cost.words()
        print(f"{state:7s} {cell.cell_id}  {labels[cell.cell_id]}".rstrip() + estimate)
    if left:
        where = f" on {', '.join(sorted(times.machines))}" if times.machines else ""
        print(f"{left} cells to run: about {hours(total)} of one-thread cells"
              + (f", plus the stages without an estimate (`?`) of {unknown} of them" if unknown else "")
              + (f"; {borrowed} of them estimated from other tasks' or models' records" if borrowed else "")
              + f" (median stage times of {times.records} finished records here and in --reuse folders{where})"
              + (f"; {running} running now, not counted" if running else ""), file=sys.stderr)


def parse_until(text: str, now: datetime.datetime | None = None) -> float:
    """`--until`: `HH:MM` today or an ISO date and time, in local time unless it names an offset, as seconds since
    the epoch; a time already past is refused."""
    from prefmoe.errors import PrefMoEError

    now = now or datetime.datetime.now().astimezone()
    try:
        if len(text) <= 5 and ":" in text:
            hour, minute = (int(part) for part in text.split(":"))
            when = now.replace(hour=hour, minute=minute, second=0, microsecond=0)
        else:
            when = datetime.datetime.fromisoformat(text)
            when = when if when.tzinfo is not None else when.replace(tzinfo=now.tzinfo)
    except ValueError:
        raise PrefMoEError(f"--until {text}: not a time (give HH:MM or a date and time such as "
                           "2026-12-25T12:30)") from None
    if when <= now:
        raise PrefMoEError(f"--until {text}: that time has passed ({now:%Y-%m-%d %H:%M %Z} now); give a date for a "
                           "time after midnight, e.g. " + (now + datetime.timedelta(days=1)).strftime("%Y-%m-%dT")
                           + f"{when:%H:%M}")
    return when.timestamp()


def run_spec_command(target: str, argv: Sequence[str]) -> int:
    """Parse the options after `prefmoe bench SPEC` and run the sweep; 1 when any cell failed."""
    args = build_spec_parser().parse_args(list(argv))
    return run_spec(target, args)


def run_spec(target: str, args: argparse.Namespace) -> int:
    from prefmoe.data.locate import DataLocator
    from prefmoe.errors import PrefMoEError
    from prefmoe.experiments.spec import load_spec, parse_assignment, resolve_cells
    from prefmoe.experiments.sweep import SweepLayout, folder_selection, run_sweep

    spec = load_spec(target)
    from prefmoe.device import resolve_device

    overrides: dict[str, object] = {"preset": args.preset, "threads": args.threads,
                                    "device": str(resolve_device(args.device))}
    if args.stage is not None:
        overrides["stage"] = args.stage
    overrides.update(dict(parse_assignment(a) for a in args.assignments))
    tasks, models, seeds = args.tasks, args.models, args.seeds
    held = folder_selection(Path(args.out), spec.name)
    if held is not None:  # a rerun resumes the folder's sweep: an axis not named takes the folder's values
        tasks, models, seeds = (tasks or held.tasks), (models or held.models), (seeds or held.seeds)
    cells = resolve_cells(spec, overrides, tasks=tasks, seeds=seeds, models=models)
    named = [axis for axis in ("tasks", "models", "seeds") if getattr(args, axis) is not None]
    if held is not None and not named:
        resolved = len(cells)
        cells = [c for c in cells if c.cell_id in held.cells]
        if not cells:
            raise PrefMoEError(f"{args.out}: none of the {resolved} cells of these settings is among the folder's "
                               f"{len(held.cells)} (another --preset, --stage, --threads, --device or --set?); "
                               "name --tasks, --models or --seeds to run them here")
        print(f"[sweep] {args.out}: resuming the {len(cells)} cells it holds or earlier calls asked for "
              "(results/, spec.json); name --tasks, --models or --seeds to choose others", file=sys.stderr)
    elif held is not None:
        kept = [f"--{axis} {' '.join(map(str, getattr(held, axis)))}" for axis in ("tasks", "models", "seeds")
                if axis not in named]
        if kept:
            print(f"[sweep] {args.out}: as the folder's cells: {'; '.join(kept)}", file=sys.stderr)
    if not cells:
        raise PrefMoEError(f"{spec.source}: no cells left after --tasks/--models filters")
    until = None if args.until is None else parse_until(args.until)
    if args.list:
        print_listing(cells, SweepLayout(Path(args.out)), DataLocator.from_env(os.environ), args.reuse or [])
        return 0
    show = not args.quiet and sys.stderr.isatty()
    summary = run_sweep(spec, cells, args.out, DataLocator.from_env(os.environ), backend=args.backend,
                        address=args.address, gpus_per_cell=args.gpus_per_cell, progress=show,
                        write=lambda m: print(m, file=sys.stderr, flush=True), overrides=overrides,
                        reuse=args.reuse, until=until)
    print(f"prefmoe bench {spec.name}: {summary.total} cells; {summary.skipped} already done, {len(summary.done)} "
          f"run now, {len(summary.failed)} failed, {len(summary.missing)} missing a dataset -> {args.out}")
    if summary.reused:
        print(f"  copied from {', '.join(args.reuse)} (their records, not run again): {len(summary.reused)} cells")
    if summary.failed:
        print(f"  failures (error in {args.out}/failures/<cell>.json): {', '.join(summary.failed)}")
    if summary.missing:
        print(f"  missing (reason in {args.out}/missing/<cell>.json): {len(summary.missing)} cells")
    if summary.elsewhere:
        print(f"  left to another runner of this folder (held or finished meanwhile): {', '.join(summary.elsewhere)}")
    if summary.deferred:
        print(f"  deferred (estimated to end after --until {args.until}; a later call runs them): "
              f"{len(summary.deferred)} cells")
    print(f"  report: prefmoe report {args.out}")
    return 1 if summary.failed else 0


if __name__ == "__main__":  # `python -m prefmoe.cli.sweep SPEC ...`, the same as `prefmoe bench SPEC ...`
    from prefmoe.errors import PrefMoEError

    if len(sys.argv) < 2 or sys.argv[1].startswith("-"):
        build_spec_parser("python -m prefmoe.cli.sweep SPEC").print_help()
        sys.exit(0)
    try:
        sys.exit(run_spec_command(sys.argv[1], sys.argv[2:]))
    except PrefMoEError as exc:
        print(f"prefmoe: error: {exc}", file=sys.stderr)
        sys.exit(2)
