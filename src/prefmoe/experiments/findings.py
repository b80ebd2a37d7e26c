"""The report's findings: plain statements of what a sweep's numbers show (and how much they can show)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from prefmoe.experiments.report_tables import MainTable
from prefmoe.experiments.statistics import MIN_PAIRS_FOR_CI, trend
from prefmoe.experiments.sweep_data import PLOTTED_FIELDS, SHORT_NAMES, SweepData, fmt_value, is_reference, model_rank


def findings(data: SweepData, table: MainTable, paired: list[dict[str, Any]]) -> list[str]:
    """Plain statements of what these numbers show (and how much they can show)."""
    out = []
    seeds = sorted({r.seed for r in data.rows})
    presets = sorted({str(r.config.get("preset", "-")) for r in data.rows})
    out.append(f"{sum(r.status == 'done' for r in data.rows)} finished runs, "
               f"{sum(r.status == 'failed' for r in data.rows)} failed, "
               f"{sum(r.status == 'missing' for r in data.rows)} missing a dataset; seeds {seeds}; preset "
               f"{', '.join(presets)}; main metric: {data.metric_name}.")
    if "smoke" in presets:
        out.append("The smoke preset trains for a few updates only: these numbers check that the pipeline runs "
                   "end to end and say nothing about which method is better.")
    for domain, tasks in table.average_tasks.items():
        ranked = sorted(((c.mean, col) for (d, col), c in table.averages.items()
                         if d == domain and not is_reference(col) and c.mean is not None), reverse=True)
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
        out.append(f"{p['model']} minus {p['baseline']}: {p['mean_diff']:+.1f} ({interval}) over {p['n_pairs']} "
                   f"matched runs; higher on {p['tasks_won']} of {p['n_tasks']} tasks; {verdict}.")
    return out


def trend_findings(data: SweepData) -> list[str]:
    """For each ablated setting: the main metric at each of its values, per domain and column family, as the
    report's plot draws it (`statistics.trend`: the mean over seeds of each seed's mean over tasks)."""
    out = []
    for name in PLOTTED_FIELDS:
        if name not in data.varying:
            continue
        prefix = f"{SHORT_NAMES.get(name, name)}="
        series = trend(data, name)
        for (domain, family), by_x in sorted(series.items(),
                                             key=lambda kv: (kv[0][0], model_rank(kv[0][1].split(" ")[0]), kv[0][1])):
            points = ", ".join(f"{prefix}{fmt_value(x)} {np.mean(list(seeds.values())):.1f}"
                               for x, seeds in sorted(by_x.items()))
            out.append(f"{family} by {name}, {domain} (mean over seeds of each seed's mean over tasks): {points}.")
    return out
