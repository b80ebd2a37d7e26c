"""Reports of a sweep folder: Table 1-style tables (Markdown, LaTeX, CSV), paired comparisons, reward metrics, plots.

A column is a reward model (or `oracle` / `zero` / `bc`) plus the values of the other settings that vary across the
sweep's cells (`prefmoe K=2`, `mr flip=0.1`); rows are tasks, grouped by domain. Each cell shows mean +- std over
seeds. Sweeps run with `--stage reward` have no policy score: their main table is the reward model's accuracy on
the task reward (ground-truth accuracy), in percent.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.atomic import read_json, write_text
from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD, get_task
from prefmoe.errors import PrefMoEError
from prefmoe.experiments.headroom import headroom_markdown, headroom_rows
from prefmoe.experiments.pipeline import REFERENCE_METHODS
from prefmoe.experiments.published import PUBLISHED_CAVEAT, published
from prefmoe.experiments.readouts import readout_markdown, readout_rows
from prefmoe.experiments.router_report import router_markdown, router_rows
from prefmoe.experiments.statistics import bootstrap_ci
from prefmoe.experiments.sweep import FAILURES, MISSING, RESULTS, load_records

DOMAINS = (LOCOMOTION, ANTMAZE, METAWORLD)
DOMAIN_NAMES = {LOCOMOTION: "D4RL Locomotion", ANTMAZE: "AntMaze", METAWORLD: "MetaWorld"}
DOMAIN_METRICS = {LOCOMOTION: "normalized score", ANTMAZE: "normalized score", METAWORLD: "success rate, %"}
# Settings that never name a column: they identify the cell. Anything else that varies (the thread count or the
# device too: results depend on them) becomes part of the column's name.
_NOT_COLUMNS = {"task", "seed", "model", "dataset", "labels"}
_SHORT = {"experts": "K", "flip_rate": "flip", "subsample": "N", "annotators": "crowd", "balance_coef": "lambda"}
# Fields that belong to one model's architecture: ignored when matching PrefMoE with a baseline.
_MODEL_FIELDS = {"experts", "balance_coef"}
PREFMOE = "prefmoe"
MIN_PAIRS_FOR_CI = 5
"""Below this many matched runs the findings call the bootstrap interval uninformative."""
MODEL_ORDER = ("mr", "pt", "rime", "mr-ensemble", "prefmmt", "prefmmt-wide", "prefmoe-uniform", PREFMOE,
               *REFERENCE_METHODS)


def _model_rank(model: str) -> int:
    # A model this list does not know sits with PrefMoE, before the reference columns.
    return MODEL_ORDER.index(model) if model in MODEL_ORDER else MODEL_ORDER.index(PREFMOE)


@dataclass
class Row:
    """One cell of the sweep, flattened."""

    cell_id: str
    status: str
    """`done`, `failed` or `missing`."""
    config: dict[str, Any]
    column: str = ""
    context: tuple[tuple[str, Any], ...] = ()
    """The column's non-model settings (matched in paired comparisons)."""
    score: float | None = None
    reward: dict[str, Any] = field(default_factory=dict)
    reason: str = ""
    evaluation: dict[str, Any] = field(default_factory=dict)
    """The policy's final evaluation (score, ci95, episodes); empty at stage `reward`."""
    dataset: dict[str, Any] = field(default_factory=dict)
    """The behaviour data's summary (success_rate or normalized_score_mean, sizes)."""
    relabel: dict[str, Any] = field(default_factory=dict)
    """The relabeled rewards' fidelity against the true ones (Spearman per step, segment, episode return)."""

    @property
    def reason_line(self) -> str:
        """The reason's first line without the folders searched on the machine that ran it (reports travel)."""
        line = self.reason.splitlines()[0] if self.reason else ""
        return re.sub(r" \(looked for [^)]*\)", "", line)

    @property
    def task(self) -> str:
        return self.config["task"]

    @property
    def model(self) -> str:
        return self.config["model"]

    @property
    def seed(self) -> int:
        return self.config["seed"]

    @property
    def domain(self) -> str:
        return get_task(self.task).domain


@dataclass
class SweepData:
    """Every row of a sweep folder and what varies across them."""

    root: Path
    rows: list[Row]
    varying: list[str]
    stage: str
    """`all` when any finished cell has a policy score, else `reward`."""
    spec: dict[str, Any]

    @property
    def metric_name(self) -> str:
        return "policy score" if self.stage == "all" else "task-reward accuracy of the reward model (%)"

    def columns(self) -> list[str]:
        """Method columns in a fixed model order (baselines first, PrefMoE last), then oracle, zero and BC."""
        keys = {r.column: (_model_rank(r.model), json.dumps(r.context, default=str), r.column) for r in self.rows}
        return sorted(keys, key=keys.__getitem__)

    def tasks(self) -> list[str]:
        order = {t: i for i, t in enumerate(dict.fromkeys(r.task for r in self.rows))}
        return sorted(order, key=lambda t: (DOMAINS.index(get_task(t).domain), order[t]))


def load_sweep(root: str | Path) -> SweepData:
    """Read results, failures and missing records of a sweep folder."""
    root = Path(root)
    if not (root / RESULTS).is_dir() and not (root / MISSING).is_dir() and not (root / FAILURES).is_dir():
        raise PrefMoEError(f"{root}: not a sweep folder (no results/, failures/ or missing/; run `prefmoe bench`)")
    spec_path = root / "spec.json"
    spec = read_json(spec_path) if spec_path.exists() else {}
    done = load_records(root, RESULTS)
    done_ids = {r["cell_id"] for r in done}
    others = [r for r in load_records(root, FAILURES) + load_records(root, MISSING) if r["cell_id"] not in done_ids]
    records = done + others
    if not records:
        raise PrefMoEError(f"{root}: the sweep folder holds no records yet")
    varying = sorted(k for k in records[0]["config"]
                     if k not in _NOT_COLUMNS and len({json.dumps(r["config"].get(k)) for r in records}) > 1)
    rows = []
    for rec in records:
        cfg = rec["config"]
        context = tuple((k, cfg.get(k)) for k in varying)
        label = " ".join([cfg["model"]] + [f"{_SHORT.get(k, k)}={_fmt_value(v)}" for k, v in context
                                           if not (k in _MODEL_FIELDS and cfg["model"] in REFERENCE_METHODS)])
        row = Row(cell_id=rec["cell_id"], status=rec.get("status", "done"), config=cfg, column=label,
                  context=tuple((k, v) for k, v in context if k not in _MODEL_FIELDS),
                  reason=rec.get("reason") or rec.get("error") or "")
        result = rec.get("result") or {}
        row.reward = result.get("reward") or {}
        row.evaluation = result.get("eval") or {}
        row.dataset = result.get("dataset") or {}
        row.relabel = result.get("relabel") or {}
        if result.get("eval") and result["eval"].get("score") is not None:
            row.score = float(result["eval"]["score"])
        rows.append(row)
    stage = "all" if any(r.score is not None for r in rows) else "reward"
    if stage == "reward":
        for row in rows:
            gt = row.reward.get("gt_accuracy")
            row.score = None if gt is None else 100.0 * float(gt)
    return SweepData(root=root, rows=rows, varying=varying, stage=stage, spec=spec)


def _fmt_value(v: Any) -> str:
    return "default" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample std (ddof 1; 0 for one value)."""
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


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

    def domain_title(self, domain: str) -> str:
        return f"{DOMAIN_NAMES[domain]} ({DOMAIN_METRICS[domain]})" if self.stage == "all" else DOMAIN_NAMES[domain]


def main_table(data: SweepData) -> MainTable:
    """Mean +- std over seeds per (task, column), best method per task, per-domain averages."""
    columns, tasks = data.columns(), data.tasks()
    by_cell: dict[tuple[str, str], list[Row]] = defaultdict(list)
    for row in data.rows:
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
    methods = [c for c in columns if not _is_reference(c)]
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
            for row in data.rows:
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
    if data.stage == "all" and not data.varying:
        for task in tasks:
            ref = published(task, PREFMOE)
            if ref is not None:
                reference[task] = ref
    return MainTable(columns, tasks, cells, averages, average_tasks, notes, reference, data.stage)


def _is_reference(column: str) -> bool:
    return column.split(" ")[0] in REFERENCE_METHODS


def _cell_text(cell: TableCell | None, bold: tuple[str, str] = ("**", "**"), pm: str = " ± ") -> str:
    if cell is None:
        return "-"
    if cell.mean is None:
        return cell.note or "-"
    text = f"{cell.mean:.1f}{pm}{cell.std:.1f}" if cell.n > 1 else f"{cell.mean:.1f} (n=1)"
    if cell.best:
        text = f"{bold[0]}{text}{bold[1]}"
    return text + (f" ({cell.note})" if cell.note else "")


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
            lines.append(f"| *{domain} average ({n} task{'s' if n > 1 else ''})* | " + " | ".join(cells)
                         + (" | |" if table.reference else " |"))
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
            out.append(f"\\textit{{{domain} average}} & " + " & ".join(cells) + (" & \\\\" if table.reference
                                                                                  else " \\\\"))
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
                w.writerow([get_task(task).domain, task, column, _csv_num(c.mean), _csv_num(c.std), c.n, int(c.best),
                            c.note])
    for (domain, column), c in table.averages.items():
        w.writerow([domain, f"{domain}-average", column, _csv_num(c.mean), _csv_num(c.std), c.n, int(c.best), ""])
    return buf.getvalue()


def _csv_num(v: float | None) -> str:
    return "" if v is None else f"{v:.4f}"


def paired_comparisons(data: SweepData) -> list[dict[str, Any]]:
    """PrefMoE columns minus each baseline column with the same other settings, over matched (task, seed)."""
    by_key: dict[tuple[str, tuple, str, int], float] = {}
    for row in data.rows:
        if row.score is not None:
            by_key[(row.column, row.context, row.task, row.seed)] = row.score
    contexts = {r.column: (r.model, r.context) for r in data.rows}
    columns = {c: contexts[c] for c in data.columns()}
    out = []
    for p_col, (p_model, p_ctx) in columns.items():
        if p_model != PREFMOE:
            continue
        for b_col, (b_model, b_ctx) in columns.items():
            if b_model in (PREFMOE, *REFERENCE_METHODS) or b_ctx != p_ctx:
                continue
            pairs = [(task, seed, score, by_key[(b_col, b_ctx, task, seed)])
                     for (col, _ctx, task, seed), score in by_key.items()
                     if col == p_col and (b_col, b_ctx, task, seed) in by_key]
            if not pairs:
                continue
            diffs = np.array([p - b for _, _, p, b in pairs])
            lo, hi = bootstrap_ci(diffs) if diffs.size > 1 else (float("nan"), float("nan"))
            tasks = sorted({t for t, *_ in pairs})
            wins = sum(np.mean([p - b for t2, _, p, b in pairs if t2 == t]) > 0 for t in tasks)
            out.append({"prefmoe": p_col, "baseline": b_col, "n_pairs": int(diffs.size), "n_tasks": len(tasks),
                        "mean_diff": float(diffs.mean()), "ci95": [lo, hi], "tasks_won": int(wins)})
    return out


def _in_table_order(data: SweepData, groups: dict[tuple[str, str], list[Any]]) -> list[tuple[str, str, list[Any]]]:
    """(task, column, items) of the non-empty groups, in the main table's task and column order."""
    return [(t, c, groups[(t, c)]) for t in data.tasks() for c in data.columns() if groups.get((t, c))]


def reward_metric_rows(data: SweepData) -> list[dict[str, Any]]:
    """Per (task, column): val and task-reward accuracy, the pool's Bayes ceiling, return Spearman, routing."""
    groups: dict[tuple[str, str], list[Row]] = defaultdict(list)
    for row in data.rows:
        if row.reward:
            groups[(row.task, row.column)].append(row)
    out = []
    for task, column, rows in _in_table_order(data, groups):
        entry: dict[str, Any] = {"task": task, "column": column, "n": len(rows)}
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
    """Per (task, column) of the PrefMoE family: mean ± std over seeds of each ROUTING_KEYS number."""
    groups: dict[tuple[str, str], list[dict[str, float | None]]] = defaultdict(list)
    experts: dict[tuple[str, str], int] = {}
    for row in data.rows:
        routing = row.reward.get("routing") if row.reward else None
        if routing:
            groups[(row.task, row.column)].append(routing_summary(routing))
            experts[(row.task, row.column)] = int(routing.get("experts", 0))
    out = []
    for task, column, runs in _in_table_order(data, groups):
        entry: dict[str, Any] = {"task": task, "column": column, "n": len(runs),
                                 "experts": experts[(task, column)]}
        for key in ROUTING_KEYS:
            vals = [r[key] for r in runs if r[key] is not None]
            entry[key] = mean_std(vals) if vals else None
        out.append(entry)
    return out


def _ms(v: tuple[float, float] | None, scale: float = 1.0, digits: int = 1) -> str:
    return "-" if v is None else f"{scale * v[0]:.{digits}f} ± {scale * v[1]:.{digits}f}"


def findings(data: SweepData, table: MainTable, paired: list[dict[str, Any]]) -> list[str]:
    """Plain statements of what these numbers show (and how much they can show)."""
    out = []
    seeds = sorted({r.seed for r in data.rows})
    presets = sorted({r.config.get("preset") for r in data.rows})
    out.append(f"{sum(r.status == 'done' for r in data.rows)} finished runs, "
               f"{sum(r.status == 'failed' for r in data.rows)} failed, "
               f"{sum(r.status == 'missing' for r in data.rows)} missing a dataset; seeds {seeds}; preset "
               f"{', '.join(presets)}; main metric: {data.metric_name}.")
    if "smoke" in presets:
        out.append("The smoke preset trains for a few updates only: these numbers check that the pipeline runs "
                   "end to end and say nothing about which method is better.")
    for domain, tasks in table.average_tasks.items():
        ranked = sorted(((c.mean, col) for (d, col), c in table.averages.items()
                         if d == domain and not _is_reference(col) and c.mean is not None), reverse=True)
        if len(ranked) >= 2:
            (m1, c1), (m2, c2) = ranked[0], ranked[1]
            plural = "s" if len(tasks) > 1 else ""
            out.append(f"{domain} ({len(tasks)} task{plural}): the highest average is {c1} at {m1:.1f}, then {c2} "
                       f"at {m2:.1f} (a gap of {m1 - m2:.1f}).")
    out += trend_findings(data)
    for p in paired:
        lo, hi = p["ci95"]
        if p["n_pairs"] < MIN_PAIRS_FOR_CI:
            runs = f"{p['n_pairs']} matched run{'s' if p['n_pairs'] > 1 else ''}"
            verdict = f"only {runs}: too few for the interval to mean much"
        elif lo > 0:
            verdict = "the interval lies above 0"
        elif hi < 0:
            verdict = "the interval lies below 0"
        else:
            verdict = "the interval includes 0, so this sweep does not separate them"
        interval = "no interval" if math.isnan(lo) else f"95% bootstrap CI {lo:+.1f} to {hi:+.1f}"
        out.append(f"{p['prefmoe']} minus {p['baseline']}: {p['mean_diff']:+.1f} ({interval}) over {p['n_pairs']} "
                   f"matched runs; higher on {p['tasks_won']} of {p['n_tasks']} tasks; {verdict}.")
    return out


def trend_findings(data: SweepData) -> list[str]:
    """For each ablated setting: the main metric at each of its values, per column family (mean over runs)."""
    from prefmoe.experiments.report_plots import PLOTTED_FIELDS

    out = []
    for name in PLOTTED_FIELDS:
        if name not in data.varying:
            continue
        prefix = f"{_SHORT.get(name, name)}="
        values: dict[str, dict[Any, list[float]]] = defaultdict(lambda: defaultdict(list))
        for row in data.rows:
            if row.score is not None and row.config.get(name) is not None:
                family = " ".join(p for p in row.column.split(" ") if not p.startswith(prefix))
                values[family][row.config[name]].append(row.score)
        for family, by_x in sorted(values.items(), key=lambda kv: (_model_rank(kv[0].split(" ")[0]), kv[0])):
            points = ", ".join(f"{prefix}{_fmt_value(x)} {np.mean(v):.1f}" for x, v in sorted(by_x.items()))
            out.append(f"{family} by {name} (mean over tasks and seeds): {points}.")
    return out


def write_report(root: str | Path, out: str | Path | None = None, plots: bool = True) -> dict[str, Path]:
    """Write report.md, table.tex, table.csv, cells.csv, paired.csv and plots/*.png; returns what was written."""
    data = load_sweep(root)
    out = Path(out) if out is not None else data.root / "report"
    table = main_table(data)
    paired = paired_comparisons(data)
    reward_rows = reward_metric_rows(data)
    written: dict[str, Path] = {}
    spec_name = data.spec.get("name", data.root.name)
    caption = (f"{spec_name}: {data.metric_name}, mean ± std over seeds; bold: best method per task "
               f"(oracle, zero and BC are references)")
    write_text(out / "table.tex", table_latex(table, caption))
    write_text(out / "table.csv", table_csv(table))
    write_text(out / "cells.csv", _cells_csv(data))
    write_text(out / "paired.csv", _paired_csv(paired))
    written.update({k: out / k for k in ("table.tex", "table.csv", "cells.csv", "paired.csv")})
    figures: list[Path] = []
    if plots:
        from prefmoe.experiments.report_plots import write_plots

        figures = write_plots(data, out / "plots")
    intro = f"Sweep `{spec_name}` ({len(data.rows)} cells). {data.spec.get('description', '')}".strip()
    md = [f"# Report: {spec_name}", "", intro, "", "## What the numbers show", ""]
    md += [f"- {line}" for line in findings(data, table, paired)]
    md += ["", f"## Main table: {data.metric_name}", "", caption + ".", "", table_markdown(table), ""]
    if table.notes:
        md += ["Cells without a number:", ""] + [f"- {t}: {why}" for t, why in table.notes.items()] + [""]
    if table.reference:
        md += [f"Note: {PUBLISHED_CAVEAT}", "", "### Published reference (the paper's Table 1)", "",
               published_markdown(table.tasks), ""]
    if paired:
        md += _md_section(
            "Paired comparisons",
            "Differences in the main metric between PrefMoE and each baseline over runs matched by task, seed and "
            "every other setting; 95% percentile bootstrap over the matched runs.",
            ["PrefMoE", "baseline", "mean difference", "95% CI", "matched runs", "tasks higher"],
            [[p["prefmoe"], p["baseline"], f"{p['mean_diff']:+.2f}", _ci_text(p["ci95"]), str(p["n_pairs"]),
              f"{p['tasks_won']} / {p['n_tasks']}"] for p in paired])
    if reward_rows:
        md += _md_section(
            "Reward-model metrics",
            "Validation accuracy on held-out crowd labels, accuracy on the task reward's preferences, the pool's "
            "Bayes ceiling (the best validation accuracy any model can reach on these noisy labels), the Spearman "
            "correlation of predicted and true segment returns, and the AMI of the expert choice with the "
            "annotator type (PrefMoE family). Percent, mean ± std over seeds.",
            ["task", "column", "seeds", "val acc", "task-reward acc", "Bayes ceiling", "return Spearman", "AMI type"],
            [[r["task"], r["column"], str(r["n"]), _ms(r["val_accuracy"], 100), _ms(r["gt_accuracy"], 100),
              _ms(r["bayes_ceiling"], 100), _ms(r["return_spearman"], 1, 3), _ms(r["ami_type"], 1, 3)]
             for r in reward_rows])
    routing = routing_rows(data)
    if routing:
        md += _md_section(
            "Routing",
            "PrefMoE-family runs, on the validation pairs' segments: the routing mutual information H(mean g) - "
            "mean H(g) (0 when the router gives every segment the same weights), the mean routing entropy (nats), "
            "the largest expert's share of the load (1/K when balanced), and the adjusted mutual information of "
            "each pair's argmax expert with its annotator's latent type, its annotator and whether its label was "
            "corrupted (0 = chance). Mean ± std over seeds.",
            ["task", "column", "seeds", "K", "routing MI", "routing entropy", "max expert load", "AMI type",
             "AMI annotator", "AMI corrupted"],
            [[r["task"], r["column"], str(r["n"]), str(r["experts"]), _ms(r["mutual_information"], 1, 4),
              _ms(r["entropy"], 1, 3), _ms(r["max_load"], 1, 3), _ms(r["ami_type"], 1, 3),
              _ms(r["ami_annotator"], 1, 3), _ms(r["ami_corrupted"], 1, 3)] for r in routing])
    readouts = readout_rows(data)
    if readouts:
        md += readout_markdown(readouts)
    md += router_markdown(router) if (router := router_rows(data)) else []
    headroom = headroom_rows(data)
    if headroom:
        md += headroom_markdown(headroom)
        if plots:
            from prefmoe.experiments.report_plots import plot_headroom, save_figure

            figures.append(save_figure(plot_headroom(headroom), out / "plots" / "headroom.png"))
    if figures:
        md += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in figures] + [""]
    md += ["## Files", "", "`table.tex`, `table.csv` (the main table), `cells.csv` (every cell), `paired.csv`.", ""]
    write_text(out / "report.md", "\n".join(md))
    written["report.md"] = out / "report.md"
    for p in figures:
        written[f"plots/{p.name}"] = p
    return written


def _md_section(title: str, caption: str, header: list[str], rows: list[list[str]]) -> list[str]:
    """Markdown lines of a `## title` section: its caption, then a table of `header` and `rows`."""
    return [f"## {title}", "", caption, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows), ""]


def _ci_text(ci: list[float]) -> str:
    return "-" if math.isnan(ci[0]) else f"{ci[0]:+.2f} to {ci[1]:+.2f}"


def _cells_csv(data: SweepData) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["cell_id", "status", "task", "column", "model", "seed", *data.varying, "score", "val_accuracy",
                "gt_accuracy", "bayes_ceiling", "return_spearman", *ROUTING_KEYS, "reason"])
    for r in data.rows:
        routing = routing_summary(r.reward.get("routing") or {})
        w.writerow([r.cell_id, r.status, r.task, r.column, r.model, r.seed, *(r.config.get(k) for k in data.varying),
                    _csv_num(r.score), *(r.reward.get(k, "") if r.reward.get(k) is not None else "" for k in
                                         ("val_accuracy", "gt_accuracy", "bayes_ceiling", "return_spearman")),
                    *("" if routing[k] is None else routing[k] for k in ROUTING_KEYS),
                    r.reason_line])
    return buf.getvalue()


def _paired_csv(paired: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["prefmoe", "baseline", "mean_diff", "ci95_low", "ci95_high", "n_pairs", "n_tasks", "tasks_won"])
    for p in paired:
        w.writerow([p["prefmoe"], p["baseline"], f"{p['mean_diff']:.4f}", f"{p['ci95'][0]:.4f}",
                    f"{p['ci95'][1]:.4f}", p["n_pairs"], p["n_tasks"], p["tasks_won"]])
    return buf.getvalue()
