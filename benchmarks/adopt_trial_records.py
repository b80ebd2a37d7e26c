"""Copy a headroom trial's records into the headroom sweep when they are the runs its cells now make (issue 17).

A trial that set `policy_steps` in its cells (`headroom-trials/steps-300k/`) has other cell ids than the headroom
sweep's, whose cells take the same value from `rl.config.TASK_SETTINGS` once it is kept. For each model of the task,
this checks that the trial record is complete and trained with the very policy config the headroom cell now
resolves, sets the headroom cell's stale record aside (`experiments.sweep.set_aside_stale`), and writes the trial's
record under the headroom cell's id and config, marked `reused_from` (the trial folder) and `same_run_as` (its cell).

    python benchmarks/adopt_trial_records.py hopper-medium-replay docs/results/headroom-trials/steps-300k \
        docs/results/headroom-cpu
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prefmoe.atomic import write_json
from prefmoe.envs.tasks import get_task
from prefmoe.experiments import sweep
from prefmoe.experiments.pipeline import policy_config
from prefmoe.experiments.spec import load_spec, parse_spec, resolve_cells

OVERRIDES = {"preset": "cpu", "threads": 1, "device": "cpu"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("trial", type=Path, help="the trial's sweep folder (holds trial-spec.json)")
    parser.add_argument("sweep", type=Path, help="the headroom sweep folder")
    args = parser.parse_args()
    head, trial = sweep.SweepLayout(args.sweep), sweep.SweepLayout(args.trial)
    cells = {c.config.model: c for c in resolve_cells(load_spec("headroom"), OVERRIDES, tasks=[args.task])}
    spec = parse_spec(json.loads((trial.root / "trial-spec.json").read_text()))
    for tc in resolve_cells(spec, OVERRIDES, tasks=[args.task]):
        cell = cells[tc.config.model]
        record = json.loads(trial.result(tc.cell_id).read_text())
        problem = sweep.record_problem(record, sweep.RESULTS, tc)
        if problem is not None:
            raise SystemExit(f"{tc.cell_id}: {problem}")
        used = record["result"].get("policy_config")
        now = policy_config(cell.config, get_task(cell.config.task)).to_dict()
        if not isinstance(used, dict) or sweep.changed_settings(used, now):
            raise SystemExit(f"{tc.cell_id}: not the run {cell.cell_id} makes under the current presets")
        sweep.set_aside_stale(head, cell, print)
        copy = {**record, "cell_id": cell.cell_id, "config": cell.config.to_dict(),
                "reused_from": trial.root.name, "same_run_as": tc.cell_id}
        problem = sweep.record_problem(copy, sweep.RESULTS, cell)
        if problem is not None:
            raise SystemExit(f"{cell.cell_id}: {problem}")
        write_json(head.result(cell.cell_id), copy)
        print(f"{tc.cell_id} -> {cell.cell_id}: {record['result']['eval']['score']:.1f}")


if __name__ == "__main__":
    main()
