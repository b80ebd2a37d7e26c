"""The report's PNG figures (matplotlib, Agg): the metric against an ablated setting, noise retention, routing
load and reward-model accuracy against the Bayes ceiling. Error bars are the std over seeds."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prefmoe.atomic import atomic_path
from prefmoe.envs.tasks import SUCCESS_RATE, get_task
from prefmoe.experiments.statistics import trend
from prefmoe.experiments.sweep_data import PLOTTED_FIELDS, Row, SweepData, by_reward_model

if TYPE_CHECKING:
    from prefmoe.experiments.headroom import HeadroomRow

AXIS_LABELS = {"experts": "number of experts K", "flip_rate": "extra label flip rate", "subsample":
               "annotators in the pool (N_ann)", "annotators": "crowd size", "balance_coef": "load-balance lambda"}


def write_plots(data: SweepData, out: Path) -> list[Path]:
    """Every figure the sweep's cells support; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    written = []
    for name in PLOTTED_FIELDS:
        if name in data.varying:
            written.append(_save(plot_versus(data, name), out / f"score_vs_{name}.png"))
            if name == "flip_rate":
                written.append(_save(plot_versus(data, name, retention=True), out / "retention_vs_flip_rate.png"))
    if any((r.reward.get("routing") or {}).get("utilization") for r in data.rows):
        written.append(_save(plot_routing(data), out / "routing.png"))
    if any(r.reward.get("val_accuracy") is not None for r in data.rows):
        written.append(_save(plot_reward_metrics(data), out / "reward_metrics.png"))
    if data.stage == "all" and any(r.score is not None for r in data.rows):
        written.append(_save(plot_scores(data), out / "policy_scores.png"))
    if any(r.evaluation.get("evaluations") for r in data.rows):
        written.append(_save(plot_learning_curves(data), out / "learning_curves.png"))
    return written


def save_figure(fig: Any, path: Path) -> Path:
    """Write `fig` as a PNG atomically and close it."""
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def plot_versus(data: SweepData, name: str, retention: bool = False) -> Any:
    """The main metric (domain average over tasks, per seed) against `name`, one line per column family."""
    import matplotlib.pyplot as plt

    series = trend(data, name)
    domains = sorted({d for d, _ in series})
    fig, axes = plt.subplots(1, max(1, len(domains)), figsize=(5.2 * max(1, len(domains)), 3.8), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=False):
        n_tasks = len({r.task for r in data.rows if r.domain == domain and r.score is not None})  # with data
        all_x = [x for (d, _), by_x in series.items() if d == domain for x in by_x]
        nudge, singles = 0.04 * ((max(all_x) - min(all_x)) or 1.0), 0
        for (d, label), by_x in sorted(series.items()):
            if d != domain:
                continue
            xs = sorted(by_x)
            means, stds = [], []
            base = by_x.get(0.0) if retention else None
            if retention and not base:
                continue
            for x in xs:
                per_seed = by_x[x]
                if base is not None:
                    per_seed = {s: v / base[s] for s, v in per_seed.items() if s in base and base[s] != 0}
                vals = np.array(list(per_seed.values()))
                means.append(vals.mean() if vals.size else np.nan)
                stds.append(vals.std(ddof=1) if vals.size > 1 else 0.0)
            shown = xs
            if len(xs) == 1:  # one-point controls at the same x would hide each other: nudge them apart
                singles += 1
                shown = [xs[0] + nudge * singles]
            ax.errorbar(shown, means, yerr=stds, marker="o", capsize=3, label=label)
        ax.set_xlabel(AXIS_LABELS.get(name, name))
        if name == "experts" or name == "subsample":
            ax.set_xticks(sorted({x for (d, _), by_x in series.items() if d == domain for x in by_x}))
        ax.set_ylabel("retention (score / score at flip 0)" if retention else data.metric_name)
        ax.set_title(f"{domain} ({n_tasks} task{'s' if n_tasks > 1 else ''})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{'retention' if retention else data.metric_name} vs {AXIS_LABELS.get(name, name)}; "
                 "error bars: std over seeds", fontsize=9)
    fig.tight_layout()
    return fig


def plot_routing(data: SweepData) -> Any:
    """Mean expert load per column (PrefMoE family) and, where recorded, load per annotator type."""
    import matplotlib.pyplot as plt

    groups: dict[str, list[Row]] = {}
    for task, label, rows in by_reward_model(data):
        routed = [r for r in rows if (r.reward.get("routing") or {}).get("utilization")]
        if routed:
            groups[f"{task}\n{label}"] = routed
    by_type = any((r.reward["routing"].get("load_by_type")) for rows in groups.values() for r in rows)
    n = len(groups)
    fig, axes = plt.subplots(1 + by_type, 1, figsize=(max(5.0, 1.2 * n + 2), 3.6 * (1 + by_type)), squeeze=False)
    ax = axes[0][0]
    labels = list(groups)  # task, then model order
    k_max = max(len(r.reward["routing"]["utilization"]) for rows in groups.values() for r in rows)
    width = 0.8 / k_max
    for k in range(k_max):
        means, stds = [], []
        for label in labels:
            vals = [r.reward["routing"]["utilization"][k] for r in groups[label]
                    if len(r.reward["routing"]["utilization"]) > k]
            means.append(np.mean(vals) if vals else np.nan)
            stds.append(np.std(vals, ddof=1) if len(vals) > 1 else 0.0)
        ax.bar(np.arange(n) + (k - (k_max - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=f"expert {k}")
    ticks = []
    for label in labels:
        amis = [a for a in (r.reward["routing"].get("ami_type") for r in groups[label]) if a is not None]
        task, column = label.split("\n", 1)
        text = "\n".join([task, *column.split(" ")])  # one setting per line, so long column names do not overlap
        ticks.append(text + (f"\nAMI(type) {round(float(np.mean(amis)), 2) or 0.0:.2f}" if amis else ""))
    ax.set_xticks(np.arange(n), ticks, fontsize=7)
    ax.set_ylabel("mean gate weight (load)")
    ax.set_title("PrefMoE routing: expert load per run group (error bars: std over seeds)", fontsize=9)
    ax.legend(fontsize=7)
    if by_type:
        _plot_load_by_type(axes[1][0], groups)
    fig.tight_layout()
    return fig


def _plot_load_by_type(ax: Any, groups: dict[str, list[Row]]) -> None:
    """Stacked expert load per annotator type, averaged over seeds (first run group that records it; the seeds that
    record a type's load on an expert: a hand-edited record may hold fewer)."""
    label, rows = next((k, v) for k, v in groups.items() if any(r.reward["routing"].get("load_by_type") for r in v))
    tables = [r.reward["routing"]["load_by_type"] for r in rows if r.reward["routing"].get("load_by_type")]
    types = sorted(tables[0])
    load = np.array([[np.mean([t[ty][k] for t in tables if k < len(t.get(ty, ()))] or [np.nan])
                      for k in range(len(tables[0][types[0]]))] for ty in types])  # (types, K)
    bottom = np.zeros(len(types))
    for k in range(load.shape[1]):
        ax.bar(types, load[:, k], bottom=bottom, label=f"expert {k}")
        bottom += load[:, k]
    ax.set_ylabel("share of gate weight")
    ax.set_xlabel("annotator latent type (simulated crowd)")
    ax.set_title(f"expert load per annotator type: {label.replace(chr(10), ' ')}", fontsize=9)
    ax.legend(fontsize=7)


def plot_reward_metrics(data: SweepData) -> Any:
    """Per cell: validation and task-reward accuracy against the pool's Bayes ceiling, and return Spearman.

    The legend sits below the panels and the Spearman boxes lie on their side, so long column names neither cover
    the data nor overlap each other; the accuracy axes zoom to the data (the diagonal is the ceiling)."""
    import matplotlib.pyplot as plt

    models: dict[str, list[Row]] = defaultdict(list)  # each reward model once, not once per readout column
    for _task, label, rows in by_reward_model(data):
        models[label] += rows
    columns = list(models)
    colors = {c: plt.cm.tab20(i % 20) for i, c in enumerate(columns)}
    spear = [[r.reward["return_spearman"] for r in models[c] if r.reward.get("return_spearman") is not None]
             for c in columns]
    keep = [(c, s) for c, s in zip(columns, spear, strict=True) if s]
    fig, axes = plt.subplots(1, 3, figsize=(15, max(4.2, 0.28 * len(keep) + 2.0)),
                             gridspec_kw={"width_ratios": [1, 1, 1.3]})
    for key, ax, title in (("val_accuracy", axes[0], "validation accuracy (crowd labels)"),
                           ("gt_accuracy", axes[1], "accuracy on task-reward preferences")):
        values: list[float] = []
        for c in columns:
            pts = [(r.reward["bayes_ceiling"], r.reward[key]) for r in models[c]
                   if r.reward.get(key) is not None and r.reward.get("bayes_ceiling") is not None]
            if pts:
                a = np.array(pts)
                values += list(a.ravel())
                ax.scatter(a[:, 0], a[:, 1], s=18, color=colors[c], label=c if key == "val_accuracy" else None)
        lims = [min(values) - 0.03, max(values) + 0.03] if values else [0.4, 1.0]
        ax.plot(lims, lims, "k--", lw=0.8, label="accuracy = ceiling" if key == "val_accuracy" else None)
        ax.set_xlim(lims)
        ax.set_ylim(lims)
        ax.set_xlabel("Bayes ceiling of the pool")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
    if keep:
        axes[2].boxplot([s for _, s in keep], orientation="horizontal")
        axes[2].set_yticks(range(1, len(keep) + 1), [c for c, _ in keep], fontsize=7)
        axes[2].invert_yaxis()
    axes[2].set_xlabel("Spearman(predicted, true segment return)")
    axes[2].grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, max(len(labels), 1)), fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    tasks = sorted({r.task for r in data.rows if r.reward})
    fig.suptitle(f"reward-model metrics per run ({len(tasks)} task{'s' if len(tasks) > 1 else ''}: "
                 f"{', '.join(tasks[:4])}{' ...' if len(tasks) > 4 else ''})", fontsize=9)
    rows_of_legend = -(-len(labels) // 4)
    fig.tight_layout(rect=(0, 0.04 * rows_of_legend + 0.02, 1, 1))
    return fig


def plot_headroom(rows: list[HeadroomRow]) -> Any:
    """Left: oracle, zero and BC per task with their 95% intervals; right: headroom per task against the threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prefmoe.experiments.headroom import HEADROOM_THRESHOLD, METHODS

    rows = [r for r in rows if r.headroom is not None or any(r.estimates.values())]
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 0.45 * len(rows) + 2.2), sharey=True,
                                      gridspec_kw={"width_ratios": [3, 2]})
    y = np.arange(len(rows))
    for i, method in enumerate(METHODS):
        means, err = [], [[], []]
        for r in rows:
            e = r.estimates.get(method)
            means.append(np.nan if e is None else e.mean)
            # clipped at 0: a Wilson bound at 0 or 100 % can sit a rounding error past the mean
            err[0].append(0.0 if e is None else max(e.mean - e.lo, 0.0))
            err[1].append(0.0 if e is None else max(e.hi - e.mean, 0.0))
        left.errorbar(means, y + (i - 1) * 0.22, xerr=err, fmt="o", capsize=3, label=method, markersize=5)
    behaviour = [np.nan if r.behaviour is None else r.behaviour for r in rows]
    left.scatter(behaviour, y, marker="|", s=200, color="grey", label="behaviour data", zorder=3)
    left.set_yticks(y, [r.task for r in rows])
    left.invert_yaxis()
    left.set_xlabel("final policy score (normalized score or success %), 95% interval")
    left.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2 - 0.35 / max(len(rows), 1)), ncol=4, frameon=False)
    heads = [np.nan if r.headroom is None else r.headroom for r in rows]
    colors = ["tab:green" if h >= HEADROOM_THRESHOLD else "tab:red" for h in np.nan_to_num(heads, nan=-1e9)]
    right.barh(y, np.nan_to_num(heads), color=colors)
    right.axvline(HEADROOM_THRESHOLD, color="black", linestyle="--", linewidth=1)
    right.axvline(0, color="grey", linewidth=0.8)
    right.set_xlabel(f"headroom = oracle - max(zero, BC), points (dashed: {HEADROOM_THRESHOLD:g})")
    for yi, r in zip(y, rows, strict=True):
        if r.headroom is None:
            right.text(0, yi, "  not run: " + r.verdict, va="center", fontsize=8, color="grey")
    fig.suptitle("Headroom per task at this budget")
    fig.tight_layout()
    return fig


def score_limits(task: str, scores: list[float]) -> tuple[float, float]:
    """Axis limits for a task's policy scores: 0-100 for a success rate, else the scores' range with 0 in it (and
    some width when every score is the same, as when every run fails)."""
    if get_task(task).metric == SUCCESS_RATE:
        return -2.0, 102.0
    lo, hi = min([0.0, *scores]), max([0.0, *scores])
    pad = max(0.05 * (hi - lo), 1.0)
    return lo - pad, hi + pad


def plot_scores(data: SweepData) -> Any:
    """The main table as a figure: the final policy score per task and column, one dot per seed, the mean as a bar
    (one panel per task, since tasks have different metrics and scales)."""
    import matplotlib.pyplot as plt

    tasks, columns = data.tasks(), data.columns()
    tasks = [t for t in tasks if any(r.task == t and r.score is not None for r in data.rows)]
    ncols = min(3, len(tasks))
    nrows = -(-len(tasks) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 0.32 * len(columns) * nrows + 1.6 * nrows),
                             squeeze=False)
    for ax, task in zip(axes.ravel(), tasks, strict=False):
        for i, column in enumerate(columns):
            scores = [r.score for r in data.rows if r.task == task and r.column == column and r.score is not None]
            if scores:
                ax.barh(i, np.mean(scores), color="tab:blue" if not column.startswith(("oracle", "zero", "bc"))
                        else "tab:grey", alpha=0.5)
                ax.scatter(scores, [i] * len(scores), color="black", s=10, zorder=3)
        ax.set_yticks(range(len(columns)), columns, fontsize=7)
        ax.invert_yaxis()
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("final policy score (dots: seeds; bar: mean; grey: references)", fontsize=8)
        ax.set_xlim(*score_limits(task, [r.score for r in data.rows if r.task == task and r.score is not None]))
        ax.grid(alpha=0.3, axis="x")
    for ax in axes.ravel()[len(tasks):]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig


def plot_learning_curves(data: SweepData) -> Any:
    """The periodic evaluations of every run (score against IQL updates), one panel per task, one line per column
    (mean over seeds; the shaded band spans the seeds' range)."""
    import matplotlib.pyplot as plt

    tasks = [t for t in data.tasks() if any(r.task == t and r.evaluation.get("evaluations") for r in data.rows)]
    ncols = min(3, len(tasks))
    nrows = -(-len(tasks) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.4 * nrows), squeeze=False)
    colors = {c: plt.cm.tab10(i % 10) for i, c in enumerate(data.columns())}
    for ax, task in zip(axes.ravel(), tasks, strict=False):
        for column in data.columns():
            curves: dict[int, list[float]] = defaultdict(list)
            for r in data.rows:
                if r.task == task and r.column == column:
                    for e in r.evaluation.get("evaluations") or []:
                        curves[int(e["step"])].append(float(e["score"]))
            if curves:
                steps = sorted(curves)
                mean = [np.mean(curves[s]) for s in steps]
                ax.plot(steps, mean, marker=".", color=colors[column], label=column)
                ax.fill_between(steps, [min(curves[s]) for s in steps], [max(curves[s]) for s in steps],
                                color=colors[column], alpha=0.15)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("updates")
        ax.set_ylabel("periodic evaluation score")
        ax.set_ylim(*score_limits(task, [float(e["score"]) for r in data.rows if r.task == task
                                         for e in r.evaluation.get("evaluations") or []]))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(tasks):]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig
