"""`prefmoe tasks`: the task registry."""

from __future__ import annotations

import argparse

from prefmoe.atomic import json_text
from prefmoe.envs.tasks import list_tasks


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tasks", help="list the tasks (the paper's 13 and the other D4RL variants)")
    p.add_argument("--json", action="store_true", help="print a JSON list of task objects")
    p.add_argument("--paper", action="store_true", help="only the paper's 13 tasks")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    tasks = list_tasks(paper_only=args.paper)
    if args.json:
        print(json_text([t.to_json() for t in tasks]), end="")
        return 0
    print(f"{'task':28s} {'domain':11s} {'env':20s} {'metric':17s} {'horizon':>7s}  paper  builder")
    for t in tasks:
        builder = t.builder or f"- ({t.builder_note})"
        print(
            f"{t.name:28s} {t.domain:11s} {t.env_id:20s} {t.metric:17s} {t.horizon:7d}  "
            f"{'yes' if t.in_paper else '   '}    {builder}"
        )
    return 0
