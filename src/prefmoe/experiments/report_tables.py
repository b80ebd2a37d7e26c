"""The report's tables and their writers: the main table (mean +- std over seeds per task and column, best method
per task in bold, per-domain averages) as Markdown, LaTeX and CSV; the per-(task, column) reward-model metrics and
routing numbers; and the cells.csv and paired.csv files."""

from __future__ import annotations

import csv
import functools
import io
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from prefmoe.envs.tasks import get_task
from prefmoe.experiments.published import published
from prefmoe.experiments.spec import READOUT_FIELDS
from prefmoe.experiments.statistics import mean_std
from prefmoe.experiments.sweep_data import (
    DOMAIN_METRICS,
    DOMAIN_NAMES,
    DOMAINS,
    PREFMOE,
    Row,
    SweepData,
    by_reward_model,
    is_reference,
)


def number(v: float | None, digits: int = 1, scale: float = 1.0, missing: str = "-") -> str:
    """A table cell: `scale * v` with `digits` decimals, or `missing` where there is no number."""
    return missing if v is None else f"{scale * float(v):.{digits}f}"


csv_number = functools.partial(number, digits=4, missing="")
"""A CSV cell: four decimals, empty where there is no number."""


@dataclass
class TableCell:
    mean: float | None = None
    std: float | None = None
    n: int = 0
    note: str = ""
    """`missing` / `failed` where no seed finished."""
    best: bool = False


@dataclass
class MainTable:
    columns: list[str]
    tasks: list[str]
    cells: dict[tuple[str, str], TableCell]
    averages: dict[tuple[str, str], TableCell]
    """(domain, column) -> average over the domain's tasks that every method column has."""
    average_tasks: dict[str, list[str]]
    notes: dict[str, str]
    """task -> why some of its cells are missing or failed."""
    reference: dict[str, tuple[float, float]]
    """task -> the paper's PrefMoE mean and std (empty for ablation sweeps)."""
    stage: str = "all"
    reward_only: int = 0
    """Cells left out: they stop at the reward model in a sweep of policy scores."""

    def domain_title(self, domain: str) -> str:
        return f"{DOMAIN_NAMES[domain]} ({DOMAIN_METRICS[domain]})" if self.stage == "all" else DOMAIN_NAMES[domain]


def main_table(data: SweepData) -> MainTable:
    """Mean +- std over seeds per (task, column), best method per task, per-domain averages. In a sweep of policy
    scores, the cells that stop at the reward model (stage reward) have none: they stay out of this table (the
    reward-model tables hold them)."""
    scored_rows = [r for r in data.rows if data.stage == "reward" or r.config.get("stage") != "reward"]
    scored_columns, scored_tasks = {r.column for r in scored_rows}, {r.task for r in scored_rows}
    columns = [c for c in data.columns() if c in scored_columns]
    tasks = [t for t in data.tasks() if t in scored_tasks]
    by_cell: dict[tuple[str, str], list[Row]] = defaultdict(list)
    for row in scored_rows:
        by_cell[(row.task, row.column)].append(row)
    cells: dict[tuple[str, str], TableCell] = {}
    notes: dict[str, str] = {}
    for key, rows in by_cell.items():
        scores = [r.score for r in rows if r.score is not None]
        cell = TableCell()
        if scores:
            cell.mean, cell.std = mean_std(scores)
            cell.n = len(scores)
        bad = [r for r in rows if r.status != "done"]
        if bad:
            cell.note = bad[0].status
            notes.setdefault(key[0], f"{bad[0].status}: {bad[0].reason_line}")
        cells[key] = cell
    methods = [c for c in columns if not is_reference(c)]
    for task in tasks:
        scored = [(cells[(task, c)].mean, c) for c in methods
                  if (task, c) in cells and cells[(task, c)].mean is not None]
        if len(scored) > 1:
            top = max(m for m, _ in scored)
            for m, c in scored:
                cells[(task, c)].best = math.isclose(m, top)
    averages: dict[tuple[str, str], TableCell] = {}
    average_tasks: dict[str, list[str]] = {}
    for domain in DOMAINS:
        common = [t for t in tasks if get_task(t).domain == domain
                  and all((t, c) in cells and cells[(t, c)].mean is not None for c in columns)]
        if not common:
            continue
        average_tasks[domain] = common
        for column in columns:
            per_seed: dict[int, list[float]] = defaultdict(list)
            for row in scored_rows:
                if row.column == column and row.task in common and row.score is not None:
                    per_seed[row.seed].append(row.score)
            full = [float(np.mean(v)) for v in per_seed.values() if len(v) == len(common)]
            if full:
                m, s = mean_std(full)
                averages[(domain, column)] = TableCell(mean=m, std=s, n=len(full))
        scored = [(averages[(domain, c)].mean, c) for c in methods if (domain, c) in averages]
        if len(scored) > 1:
            top = max(m for m, _ in scored)
            for m, c in scored:
                averages[(domain, c)].best = math.isclose(m, top)
    reference: dict[str, tuple[float, float]] = {}
    if data.stage == "all" and set(data.varying) <= set(READOUT_FIELDS):  # a readout names the model's column
        for task in tasks:
            ref = published(task, PREFMOE)
            if ref is not None:
                reference[task] = ref
    return MainTable(columns, tasks, cells, averages, average_tasks, notes, reference, data.stage,
                     len(data.rows) - len(scored_rows))


def _cell_text(cell: TableCell | None, bold: tuple[str, str] = ("**", "**"), pm: str = " ± ") -> str:
    if cell is None:
        return "-"
    if cell.mean is None:
        return cell.note or "-"
    text = f"{cell.mean:.1f}{pm}{cell.std:.1f}" if cell.n > 1 else f"{cell.mean:.1f} (n=1)"
    if cell.best:
        text = f"{bold[0]}{text}{bold[1]}"
    return text + (f" ({cell.note})" if cell.note else "")


def _reference_average(table: MainTable, domain: str) -> str:
    """The paper's PrefMoE averaged over the tasks this domain's average row holds (the paper printed averages over
    all of its tasks, which a sweep of fewer tasks does not match); `-` where it printed none for one of them."""
    refs = [table.reference.get(t) for t in table.average_tasks[domain]]
    return "-" if any(r is None for r in refs) else f"{np.mean([r[0] for r in refs]):.1f}"


def table_markdown(table: MainTable) -> str:
    header = ["Task", *table.columns] + (["PrefMoE (paper)"] if table.reference else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for domain in DOMAINS:
        tasks = [t for t in table.tasks if get_task(t).domain == domain]
        if not tasks:
            continue
        lines.append(f"| *{table.domain_title(domain)}* |" + " |" * (len(header) - 1))
        for task in tasks:
            cells = [_cell_text(table.cells.get((task, c))) for c in table.columns]
            if table.reference:
                ref = table.reference.get(task)
                cells.append(f"{ref[0]:.1f} ± {ref[1]:.1f}" if ref else "-")
            lines.append(f"| {task} | " + " | ".join(cells) + " |")
        if domain in table.average_tasks:
            n = len(table.average_tasks[domain])
            cells = [_cell_text(table.averages.get((domain, c))) for c in table.columns]
            if table.reference:
                cells.append(_reference_average(table, domain))
            lines.append(f"| *{DOMAIN_NAMES[domain]} average ({n} task{'s' if n > 1 else ''})* | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def published_markdown(tasks: list[str]) -> str:
    """The paper's numbers for these tasks, every method it printed, in this package's column names."""
    models = ("mr", "rime", "prefmmt", PREFMOE)
    lines = ["| Task | " + " | ".join(f"{m} (paper)" for m in models) + " |", "|" + "---|" * (len(models) + 1)]
    for task in tasks:
        refs = [published(task, m) for m in models]
        if any(r is not None for r in refs):
            lines.append(f"| {task} | " + " | ".join("-" if r is None else f"{r[0]:.1f} ± {r[1]:.1f}" for r in refs)
                         + " |")
    return "\n".join(lines)


def table_latex(table: MainTable, caption: str) -> str:
    cols = "l" + "c" * (len(table.columns) + bool(table.reference))
    header = ["Task", *(_tex(c) for c in table.columns)] + (["PrefMoE (paper)"] if table.reference else [])
    width = len(header)
    out = ["\\begin{table*}[t]", "\\centering", f"\\caption{{{_tex(caption)}}}", f"\\begin{{tabular}}{{{cols}}}",
           "\\toprule", " & ".join(f"\\textbf{{{h}}}" for h in header) + " \\\\", "\\midrule"]
    for domain in DOMAINS:
        tasks = [t for t in table.tasks if get_task(t).domain == domain]
        if not tasks:
            continue
        out.append(f"\\multicolumn{{{width}}}{{l}}{{\\textit{{{_tex(table.domain_title(domain))}}}}} \\\\")
        for task in tasks:
            cells = [_cell_text(table.cells.get((task, c)), ("\\textbf{", "}"), "$\\pm$") for c in table.columns]
            if table.reference:
                ref = table.reference.get(task)
                cells.append(f"{ref[0]:.1f}$\\pm${ref[1]:.1f}" if ref else "-")
            out.append(f"{_tex(task)} & " + " & ".join(cells) + " \\\\")
        if domain in table.average_tasks:
            cells = [_cell_text(table.averages.get((domain, c)), ("\\textbf{", "}"), "$\\pm$")
                     for c in table.columns]
            if table.reference:
                cells.append(_reference_average(table, domain))
            out.append(f"\\textit{{{_tex(DOMAIN_NAMES[domain])} average}} & " + " & ".join(cells) + " \\\\")
        out.append("\\midrule")
    out[-1] = "\\bottomrule"
    out += ["\\end{tabular}", "\\end{table*}"]
    return "\n".join(out) + "\n"


def _tex(text: str) -> str:
    text = text.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("%", "\\%").replace("&", "\\&")
    return text.replace("±", "$\\pm$")


def table_csv(table: MainTable) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["domain", "task", "column", "mean", "std", "n_seeds", "best", "note"])
    for task in table.tasks:
        for column in table.columns:
            c = table.cells.get((task, column))
            if c is not None:
                w.writerow([get_task(task).domain, task, column, csv_number(c.mean), csv_number(c.std), c.n,
                            int(c.best), c.note])
    for (domain, column), c in table.averages.items():
        w.writerow([domain, f"{domain}-average", column, csv_number(c.mean), csv_number(c.std), c.n, int(c.best), ""])
    return buf.getvalue()


def reward_metric_rows(data: SweepData) -> list[dict[str, Any]]:
    """Per (task, reward model): val and task-reward accuracy, the pool's Bayes ceiling, return Spearman, routing."""
    out = []
    for task, label, rows in by_reward_model(data):
        entry: dict[str, Any] = {"task": task, "column": label, "n": len(rows)}
        for key in ("val_accuracy", "gt_accuracy", "bayes_ceiling", "return_spearman"):
            vals = [float(r.reward[key]) for r in rows if r.reward.get(key) is not None]
            entry[key] = mean_std(vals) if vals else None
        amis = [float(r.reward["routing"]["ami_type"]) for r in rows
                if (r.reward.get("routing") or {}).get("ami_type") is not None]
        entry["ami_type"] = mean_std(amis) if amis else None
        out.append(entry)
    return out


ROUTING_KEYS = ("mutual_information", "entropy", "max_load", "ami_type", "ami_annotator", "ami_corrupted")


def routing_summary(routing: dict[str, Any]) -> dict[str, float | None]:
    """The routing numbers of one run: `max_load` is the largest expert's share of the load (1/K when balanced)."""
    util = routing.get("utilization") or []
    out: dict[str, float | None] = {k: (float(routing[k]) if routing.get(k) is not None else None)
                                    for k in ROUTING_KEYS if k != "max_load"}
    out["max_load"] = float(max(util)) if util else None
    return out


def routing_rows(data: SweepData) -> list[dict[str, Any]]:
    """Per (task, reward model) of the PrefMoE family: mean ± std over seeds of each ROUTING_KEYS number."""
    out = []
    for task, label, rows in by_reward_model(data):
        runs = [r.reward["routing"] for r in rows if r.reward.get("routing")]
        if not runs:
            continue
        entry: dict[str, Any] = {"task": task, "column": label, "n": len(runs),
                                 "experts": int(runs[-1].get("experts", 0))}
        summaries = [routing_summary(r) for r in runs]
        for key in ROUTING_KEYS:
            vals = [r[key] for r in summaries if r[key] is not None]
            entry[key] = mean_std(vals) if vals else None
        out.append(entry)
    return out


def cells_csv(data: SweepData) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["cell_id", "status", "task", "column", "model", "seed", *data.varying, "score", "val_accuracy",
                "gt_accuracy", "bayes_ceiling", "return_spearman", *ROUTING_KEYS, "reason"])
    for r in data.rows:
        routing = routing_summary(r.reward.get("routing") or {})
        w.writerow([r.cell_id, r.status, r.task, r.column, r.model, r.seed, *(r.config.get(k) for k in data.varying),
                    csv_number(r.score), *(r.reward.get(k, "") if r.reward.get(k) is not None else "" for k in
                                         ("val_accuracy", "gt_accuracy", "bayes_ceiling", "return_spearman")),
                    *("" if routing[k] is None else routing[k] for k in ROUTING_KEYS),
                    r.reason_line])
    return buf.getvalue()


def paired_csv(paired: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["model", "baseline", "mean_diff", "ci95_low", "ci95_high", "n_pairs", "n_tasks", "tasks_won"])
    for p in paired:
        w.writerow([p["model"], p["baseline"], f"{p['mean_diff']:.4f}", f"{p['ci95'][0]:.4f}",
                    f"{p['ci95'][1]:.4f}", p["n_pairs"], p["n_tasks"], p["tasks_won"]])
    return buf.getvalue()


def markdown_section(title: str, caption: str, header: list[str], rows: list[list[str]], notes: Sequence[str] = ()
                     ) -> list[str]:
    """Markdown lines of a `## title` section of a report: its caption, the `notes` as a list, then a table of
    `header` and `rows`."""
    listed = [*(f"- {n}" for n in notes), ""] if notes else []
    return [f"## {title}", "", caption, "", *listed, "| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows), ""]
