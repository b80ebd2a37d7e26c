"""Headroom under other scoring rules, from a headroom sweep's records alone (no run, no checkpoint).

The headroom report scores each policy by its final evaluation (50 episodes at the last update), as CORL does.
Issue 17's item 3 lists the checkpoint rule among the cheap changes that might open headroom. Two rules need
nothing but the periodic evaluations every record keeps (`result.eval.evaluations`: 10 episodes every 10k
updates at the cpu preset):

- `final`: the reported score (the last policy);
- `late`: the mean over the policies of the second half of training, each policy's evaluation counted once (at
  the cpu preset: 60k, 70k, 80k and 90k updates with 10 episodes each, and the final one). It averages over the
  late phase's policies instead of betting on the last one, and looks at no evaluation to choose;
- `best`: the best periodic evaluation, for reference only: it is chosen on the evaluation itself, so it is
  optimistic and is never a reported score.

- `at-Nk` (`--at N ...`): the policies around N updates, as a proxy for a shorter budget: the mean over the
  evaluations within 10k updates of N (at the cpu preset three policies, 30 episodes; the final one counts where
  N is within 10k of the end). It is a proxy, not a shorter run: the actor's cosine learning-rate schedule spans
  the whole run, so a run of N updates ends at a lower learning rate than the longer run had at N.

One seed per task gives no interval across seeds, so this prints means only; compare the headroom columns with
the report's rule (oracle - max(zero, BC), threshold 10 points). Any sweep folder works: every column (a reward
model and its readout, a reference method) gets a row per rule, and headroom is printed where the folder holds
the reference methods.

    .venv/bin/python benchmarks/headroom_scoring_rules.py docs/results/headroom-cpu [--at 30000 50000] [--json OUT]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.atomic import write_json
from prefmoe.experiments.headroom import HEADROOM_THRESHOLD, METHODS
from prefmoe.experiments.pipeline import ORACLE
from prefmoe.experiments.sweep_data import Row, load_sweep

RULES = ("final", "late", "best")
AT_WIDTH = 10_000
"""`at-Nk` averages the evaluations within this many updates of N."""


def at_rule(steps: int) -> str:
    return f"at-{steps // 1000}k"


def rule_score(row: Row, rule: str) -> float | None:
    """The row's policy score under `rule` (None for a cell without a finished policy, or without an evaluation
    near an `at-Nk` rule's N)."""
    evaluation = row.evaluation
    if row.score is None or not evaluation:
        return None
    final, end = float(row.score), int(evaluation["step"])
    periodic = [e for e in evaluation.get("evaluations") or [] if e.get("score") is not None]
    if rule == "final":
        return final
    if rule == "best":
        return max([final, *(float(e["score"]) for e in periodic)])
    if rule.startswith("at-"):
        n = int(rule.removeprefix("at-").removesuffix("k")) * 1000
        near = [float(e["score"]) for e in periodic if abs(int(e["step"]) - n) <= AT_WIDTH and int(e["step"]) < end]
        near += [final] if abs(end - n) <= AT_WIDTH else []
        return float(np.mean(near)) if near else None
    late = [float(e["score"]) for e in periodic if int(e["step"]) > end / 2 and int(e["step"]) < end]
    return float(np.mean([*late, final]))


def table(folder: Path, rules: tuple[str, ...] = RULES) -> list[dict[str, Any]]:
    """Per task: each column's mean score over seeds under every rule, and the headroom under every rule where
    the reference methods are there."""
    by_task: dict[str, dict[str, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for row in load_sweep(folder).rows:
        if row.score is not None:
            by_task[row.task][row.column or row.model].append(row)
    out = []
    for task, columns in by_task.items():
        entry: dict[str, Any] = {"task": task, "seeds": {c: len(rows) for c, rows in columns.items()}}
        for rule in rules:
            scores = {c: [rule_score(r, rule) for r in rows] for c, rows in columns.items()}
            means = {c: float(np.mean(v)) for c, v in scores.items() if v and None not in v}
            floor = [v for m, v in means.items() if m in METHODS and m != ORACLE]
            entry[rule] = {"scores": means,
                           "headroom": means[ORACLE] - max(floor) if ORACLE in means and floor else None}
        out.append(entry)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a headroom sweep folder (results/ with oracle, zero, BC cells)")
    parser.add_argument("--at", type=int, nargs="+", default=[], metavar="N",
                        help="also score the policies around N updates (rule at-Nk), e.g. --at 30000 50000")
    parser.add_argument("--json", type=Path, default=None, help="also write the table as JSON here")
    args = parser.parse_args()
    rules = (*RULES, *map(at_rule, args.at))
    rows = table(args.folder, rules)
    columns = [*METHODS, *sorted({c for e in rows for c in e["seeds"]} - set(METHODS))]
    print(f"headroom threshold {HEADROOM_THRESHOLD:g} points; scores are means over seeds (seeds per column)")
    width = {c: max(7, len(c)) for c in columns}
    print(f"{'task':28s} {'rule':7s} " + " ".join(f"{c:>{width[c]}s}" for c in columns) + f" {'headroom':>9s}  seeds")
    for entry in rows:
        for rule in rules:
            s = entry[rule]["scores"]
            cells = " ".join(f"{s[c]:{width[c]}.1f}" if c in s else f"{'-':>{width[c]}s}" for c in columns)
            head = entry[rule]["headroom"]
            print(f"{entry['task']:28s} {rule:7s} {cells} {'-' if head is None else f'{head:+.1f}':>9s}  "
                  f"{entry['seeds']}")
    if args.json is not None:
        write_json(args.json, {"folder": args.folder.name, "rules": rules, "tasks": rows})


if __name__ == "__main__":
    main()
