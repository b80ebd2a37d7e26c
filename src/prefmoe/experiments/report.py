"""Reports of a sweep folder: Table 1-style tables (Markdown, LaTeX, CSV), paired comparisons, reward metrics, plots.

A column is a reward model (or `oracle` / `zero` / `bc`) plus the values of the other settings that vary across the
sweep's cells (`prefmoe K=2`, `mr flip=0.1`); rows are tasks, grouped by domain. Each cell shows mean +- std over
seeds. Sweeps run with `--stage reward` have no policy score: their main table is the reward model's accuracy on
the task reward (ground-truth accuracy), in percent.

The parts, one concern each: `sweep_data` (reading the folder into rows and columns), `statistics` (mean +- std,
bootstrap, paired comparisons), `report_tables` (the tables and their Markdown, LaTeX and CSV writers),
`findings` (the statements), `report_plots` (the figures); this module writes report.md and the files.
"""

from __future__ import annotations

import math
from pathlib import Path

from prefmoe.atomic import write_text
from prefmoe.experiments.annotator_report import annotator_markdown, annotator_rows
from prefmoe.experiments.claims import claims, claims_csv, claims_markdown, claims_summary, table1_orderings
from prefmoe.experiments.findings import findings
from prefmoe.experiments.headroom import headroom_markdown, headroom_rows
from prefmoe.experiments.published import PUBLISHED_CAVEAT
from prefmoe.experiments.readouts import readout_choice, readout_choice_markdown, readout_markdown, readout_rows
from prefmoe.experiments.report_plots import plot_headroom, save_figure, write_plots
from prefmoe.experiments.report_tables import (
    cells_csv,
    main_table,
    markdown_section,
    paired_csv,
    published_markdown,
    reward_metric_rows,
    routing_rows,
    table_csv,
    table_latex,
    table_markdown,
)
from prefmoe.experiments.router_report import router_markdown, router_rows
from prefmoe.experiments.statistics import MIN_PAIRS_FOR_CI, bootstrap_ci, paired_comparisons
from prefmoe.experiments.sweep_data import Row, SweepData, load_sweep

__all__ = ["Row", "SweepData", "bootstrap_ci", "load_sweep", "main_table", "paired_comparisons", "routing_rows",
           "table_latex", "table_markdown", "write_report"]
"""Re-exported: the names callers and tests import from this module."""


def _ms(v: tuple[float, float] | None, scale: float = 1.0, digits: int = 1) -> str:
    return "-" if v is None else f"{scale * v[0]:.{digits}f} ± {scale * v[1]:.{digits}f}"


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
               f"(oracle, zero and BC are references)"
               + (f"; the {table.reward_only} cells that stop at the reward model are in the reward-model tables"
                  if table.reward_only else ""))
    write_text(out / "table.tex", table_latex(table, caption))
    write_text(out / "table.csv", table_csv(table))
    write_text(out / "cells.csv", cells_csv(data))
    write_text(out / "paired.csv", paired_csv(paired))
    written.update({k: out / k for k in ("table.tex", "table.csv", "cells.csv", "paired.csv")})
    figures: list[Path] = []
    if plots:
        figures = write_plots(data, out / "plots")
    intro = f"Sweep `{spec_name}` ({len(data.rows)} cells). {data.spec.get('description', '')}".strip()
    md = [f"# Report: {spec_name}", "", intro, "", "## What the numbers show", ""]
    found = claims(data)
    md += [f"- {line}" for line in findings(data, table, paired) + ([claims_summary(found)] if found else [])]
    md += ["", f"## Main table: {data.metric_name}", "", caption + ".", "", table_markdown(table), ""]
    if table.notes:
        md += ["Cells without a number:", ""] + [f"- {t}: {why}" for t, why in table.notes.items()] + [""]
    if table.reference:
        md += [f"Note: {PUBLISHED_CAVEAT}", "", "### Published reference (the paper's Table 1)", "",
               published_markdown(table.tasks), ""]
    if paired:
        md += markdown_section(
            "Paired comparisons",
            "Differences in the main metric between each proposed model the sweep has (PrefMoE, the routed likelihood "
            "mixture prefmoe-router-likelihood-sharp, the annotator-aware model, in that order) and each baseline "
            "and earlier proposed model over runs matched by task, seed and every other setting that means something "
            "for both (a Markovian model's cells hold for every readout); 95% percentile bootstrap over the matched "
            "runs.",
            ["model", "baseline", "mean difference", "95% CI", "matched runs", "tasks higher"],
            [[p["model"], p["baseline"], f"{p['mean_diff']:+.2f}", _ci_text(p["ci95"]), str(p["n_pairs"]),
              f"{p['tasks_won']} / {p['n_tasks']}"] for p in paired])
    if found:
        md += ["## Against the paper", "",
               "Each claim of the paper this sweep can speak to. Table 1: each pair of its methods, the difference of "
               "domain averages over the tasks and seeds both have here, against the paper's difference over the "
               "same tasks (recomputed from its rows). Ablations: the statistic the paper states (a gain, a "
               "retention ratio, a loss per +0.1 flip) from this sweep's columns, against its Gym-average number. "
               "95% interval: the tasks held fixed, each task's seeds resampled (5,000 resamples), over the tasks "
               "with two or more matched runs; with 3 seeds a task a percentile interval is narrower than a 95% one "
               "should be, so read a verdict near its bound as weak. Verdict: "
               "`agrees` or `reversed` when the interval excludes the null (0; 1 for a retention) on the paper's "
               "side or the other, `not separated` when it holds the null; where the paper claims no change (a flat "
               "pool-size curve), `no change` or `changes`; `too few runs` under "
               f"{MIN_PAIRS_FOR_CI} matched runs. {PUBLISHED_CAVEAT}", ""]
        if orderings := table1_orderings(data):
            md += [f"- {line}" for line in orderings] + [""]
        md += [claims_markdown(found), ""]
        write_text(out / "claims.csv", claims_csv(found))
        written["claims.csv"] = out / "claims.csv"
    if reward_rows:
        md += markdown_section(
            "Reward-model metrics",
            "Validation accuracy on held-out crowd labels, accuracy on the task reward's preferences, the pool's "
            "Bayes ceiling (the best validation accuracy any model can reach on these noisy labels), the Spearman "
            "correlation of predicted and true segment returns, and the AMI of the expert choice with the "
            "annotator type (PrefMoE family). Percent, mean ± std over seeds; a reward model that several columns "
            "relabel with (readouts, relabeling rewards) counts once.",
            ["task", "reward model", "seeds", "val acc", "task-reward acc", "Bayes ceiling", "return Spearman",
             "AMI type"],
            [[r["task"], r["column"], str(r["n"]), _ms(r["val_accuracy"], 100), _ms(r["gt_accuracy"], 100),
              _ms(r["bayes_ceiling"], 100), _ms(r["return_spearman"], 1, 3), _ms(r["ami_type"], 1, 3)]
             for r in reward_rows])
    routing = routing_rows(data)
    if routing:
        md += markdown_section(
            "Routing",
            "PrefMoE-family runs, on the validation pairs' segments: the routing mutual information H(mean g) - "
            "mean H(g) (0 when the router gives every segment the same weights), the mean routing entropy (nats), "
            "the largest expert's share of the load (1/K when balanced), and the adjusted mutual information of "
            "each pair's argmax expert with its annotator's latent type, its annotator and whether its label was "
            "corrupted (0 = chance). Mean ± std over seeds.",
            ["task", "reward model", "seeds", "K", "routing MI", "routing entropy", "max expert load", "AMI type",
             "AMI annotator", "AMI corrupted"],
            [[r["task"], r["column"], str(r["n"]), str(r["experts"]), _ms(r["mutual_information"], 1, 4),
              _ms(r["entropy"], 1, 3), _ms(r["max_load"], 1, 3), _ms(r["ami_type"], 1, 3),
              _ms(r["ami_annotator"], 1, 3), _ms(r["ami_corrupted"], 1, 3)] for r in routing])
    readouts = readout_rows(data)
    if readouts:
        md += readout_markdown(readouts)
        if (choice := readout_choice(data)) is not None:
            md += readout_choice_markdown(choice)
    annotators = annotator_rows(data)
    if annotators:
        md += annotator_markdown(annotators)
    md += router_markdown(router) if (router := router_rows(data)) else []
    headroom = headroom_rows(data)
    if headroom:
        md += headroom_markdown(headroom)
        if plots:
            figures.append(save_figure(plot_headroom(headroom), out / "plots" / "headroom.png"))
    if figures:
        md += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in figures] + [""]
    md += ["## Files", "", "`table.tex`, `table.csv` (the main table), `cells.csv` (every cell), `paired.csv`"
           + (", `claims.csv` (the claims against the paper)." if found else "."), ""]
    write_text(out / "report.md", "\n".join(md))
    written["report.md"] = out / "report.md"
    for p in figures:
        written[f"plots/{p.name}"] = p
    return written


def _ci_text(ci: list[float]) -> str:
    return "-" if math.isnan(ci[0]) else f"{ci[0]:+.2f} to {ci[1]:+.2f}"


