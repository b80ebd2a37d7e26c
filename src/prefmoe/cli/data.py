"""`prefmoe data`: list the datasets found, summarize one, and (cli/data_build.py) build one."""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from prefmoe.atomic import json_text
from prefmoe.data.locate import DataLocator, load_dataset
from prefmoe.data.summary import summarize
from prefmoe.display import number, percent
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="offline datasets: list, info, build")
    data_sub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: p.print_help() or 0)

    ls = data_sub.add_parser("list", help="datasets found in PREFMOE_DATA folders and the cache (PREFMOE_CACHE)")
    ls.add_argument("--json", action="store_true", help="print a JSON list of {task, path, where}")
    ls.set_defaults(func=run_list)

    info = data_sub.add_parser("info", help="transitions, episodes, returns, scores and recipe of a dataset")
    info.add_argument("name", nargs="?", metavar="PATH|TASK", help="a dataset file, or a task name to look up")
    info.add_argument("--dataset", metavar="PATH", help="read this file (NAME, if given, is then the task)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=run_info)

    from prefmoe.cli import data_build

    data_build.register(data_sub)


def run_list(args: argparse.Namespace) -> int:
    locator = DataLocator.from_env(os.environ)
    rows = locator.list()
    if args.json:
        print(json_text([{"task": t, "path": str(p), "where": w} for t, p, w in rows]), end="")
        return 0
    if not rows:
        folders = ", ".join(str(f) for f in locator.search_path) or "none (PREFMOE_DATA is unset)"
        print(f"no datasets found; data folders: {folders}; cache: {locator.datasets_dir}")
        return 0
    width = max(len(t or "-") for t, _, _ in rows)
    where_width = max(len(w) for _, _, w in rows)
    print(f"{'task':{width}s}  {'where':{where_width}s}  path")
    for task, path, where in rows:
        print(f"{task or '-':{width}s}  {where:{where_width}s}  {path}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    if args.name is None and args.dataset is None:
        raise PrefMoEError("data info: give a dataset PATH or a TASK name (or --dataset PATH)")
    locator = DataLocator.from_env(os.environ)
    task = None
    if args.dataset is not None:
        path = locator.resolve(args.dataset)
        task = get_task(args.name) if args.name is not None else None
    else:
        path = locator.resolve(args.name)
        if not _is_path(args.name):
            task = get_task(args.name)
    summary = summarize(load_dataset(path), task)
    if args.json:
        print(json_text(summary), end="")
    else:
        print(_table(summary))
    return 0


def _is_path(text: str) -> bool:
    try:
        get_task(text)
    except PrefMoEError:
        return True
    return False


def _run_on(s: dict[str, Any]) -> str:
    """Terminals that the trajectory runs on from (D4RL's AntMaze goal steps), if any."""
    n = s["n_terminals_run_on"]
    return f"; {number(n)} terminal steps inside episodes (the trajectory runs on)" if n else ""


def _table(s: dict[str, Any]) -> str:
    rows = [
        ("file", s["source"]),
        ("task", f"{number(s['task'])} ({number(s['domain'])}, env {number(s['env_id'])})"),
        ("transitions", f"{number(s['n_transitions'])} in {number(s['n_episodes'])} episodes "
                        f"(length mean {number(s['episode_length_mean'], 1)}, min {number(s['episode_length_min'])}, "
                        f"max {number(s['episode_length_max'])})"),
        ("dims", f"obs {s['obs_dim']}, act {s['act_dim']}"),
        ("episode return", f"mean {number(s['return_mean'], 1)} +- {number(s['return_std'], 1)} "
                           f"(min {number(s['return_min'], 1)}, max {number(s['return_max'], 1)})"),
        ("episode ends", f"{percent(s['terminal_fraction'])} terminal, {number(s['n_timeouts'])} timeouts"
                         f"{_run_on(s)}"),
    ]
    if s["normalized_score_mean"] is not None:
        rows.append(("normalized score", f"mean {number(s['normalized_score_mean'], 1)} "
                                         f"(min {number(s['normalized_score_min'], 1)}, "
                                         f"max {number(s['normalized_score_max'], 1)})"))
    if s["success_rate"] is not None:
        rows.append(("success rate", f"{percent(s['success_rate'])} of episodes "
                                     f"({number(s['n_successful_episodes'])})"))
    if s["infos"]:
        rows.append(("infos", ", ".join(s["infos"])))
    shown = {"env_id", "task"}
    for key, value in s["metadata"].items():
        if key in shown:
            continue
        text = json.dumps(value) if isinstance(value, list | dict) else str(value)
        rows.append((key, text if len(text) <= 100 else text[:97] + "..."))
    rows.append(("fingerprint", s["fingerprint"]))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:{width}s}  {v}" for k, v in rows)
