"""`prefmoe run`: the whole pipeline for one task and model; with no arguments, the main job on its default."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from typing import Any

from prefmoe.atomic import json_text
from prefmoe.cli.config_flags import add_config_flags
from prefmoe.cli.logging_args import add_logging_arguments, wandb_run
from prefmoe.cli.progress import resume_hint, say, show_bars
from prefmoe.display import MISSING, number, percent


def register(sub: argparse._SubParsersAction) -> None:
    from prefmoe.experiments.pipeline import PipelineConfig

    p = sub.add_parser(
        "run", help="dataset -> preference pool -> reward model -> relabel -> IQL -> evaluation, resumable",
        description="Run the offline PbRL pipeline for one cell; rerunning the same command resumes it. With no "
                    "arguments: button-press, a simulated 10-annotator crowd, PrefMoE, the cpu preset. Settings "
                    "come from the defaults, then --config FILE, then the flags given.",
    )
    defaults = PipelineConfig()
    # Every setting defaults to "not given" (SUPPRESS), so a flag overrides --config only where it was typed.
    p.add_argument("task", nargs="?", default=argparse.SUPPRESS, help=f"task name (default {defaults.task})")
    add_config_flags(p, PipelineConfig, skip=("task",), unset=argparse.SUPPRESS, shown=defaults)
    p.add_argument("--config", metavar="FILE",
                   help="settings from a JSON or YAML file (keys: the flags' names with underscores, e.g. "
                        "reward_epochs); flags given on the command line override it")
    p.add_argument("--out", default=None, help="run folder (default runs/<task>-<model>-<preset>-s<seed>)")
    add_logging_arguments(p, "also log the reward model's and the policy's scalars to OUT/reward/tensorboard and "
                             "OUT/policy/tensorboard")
    p.add_argument("--json", action="store_true", help="print result.json instead of the summary")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from prefmoe.data.locate import DataLocator
    from prefmoe.experiments.pipeline import PipelineConfig, resume_point, run_pipeline

    config = PipelineConfig(**pipeline_settings(args))
    out = args.out or os.path.join("runs", f"{config.task}-{config.model}-{config.preset}-s{config.seed}")
    log = (lambda _msg: None) if args.json else (lambda msg: say(msg, sys.stdout))
    with resume_hint(lambda: resume_point(out)), wandb_run(args, out, config.to_dict()) as wandb:
        result = run_pipeline(config, out, DataLocator.from_env(os.environ), log=log, progress=show_bars(args.quiet),
                              tensorboard=args.tensorboard, wandb=wandb)
    if args.json:
        print(json_text(result), end="")
    else:
        print(format_summary(result, out))
    return 0


def pipeline_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The PipelineConfig values of a `prefmoe run` call: --config FILE's, then the flags given on the line."""
    from prefmoe.experiments.pipeline import PipelineConfig

    values = PipelineConfig.values_from_file(args.config) if args.config else {}
    values.update({f.name: getattr(args, f.name) for f in dataclasses.fields(PipelineConfig) if hasattr(args, f.name)})
    return values


def format_summary(result: dict[str, Any], out: str) -> str:
    """The one-screen summary of a pipeline run."""
    from prefmoe.data.summary import behaviour_metric, behaviour_score
    from prefmoe.envs.tasks import METRIC_NAMES, SUCCESS_RATE
    from prefmoe.experiments.pipeline import STAGES

    cfg = result["config"]
    lines = [f"prefmoe run: {cfg['task']}  model {cfg['model']}  preset {cfg['preset']}  seed {cfg['seed']}  -> {out}"]
    ds = result["dataset"]
    reference = behaviour_score(ds)
    metric = behaviour_metric(ds)
    unit = "%" if metric == SUCCESS_RATE else ""
    behaviour_text = f"behaviour {METRIC_NAMES[metric]} " + (MISSING if reference is None else f"{reference:.1f}{unit}")
    lines.append(f"  dataset   {ds['n_transitions']:,} transitions, {ds['n_episodes']} episodes; {behaviour_text}")
    if "pool" in result:
        p = result["pool"]
        n = f"its {p['bayes_ceiling_n']} non-tie labels" if p.get("bayes_ceiling_n") else "the whole pool"
        lines.append(f"  labels    {p['n_pairs']} pairs from {p['n_annotators']} annotators; tie rate "
                     f"{percent(p['tie_rate'])}, agreement with the task reward {percent(p['gt_agreement'])}, "
                     f"pool Bayes ceiling {percent(p['bayes_ceiling'])} (expected over {n})")
    if "reward" in result:
        r = result["reward"]
        ci = r.get("bayes_ceiling_ci95")
        spread = f", 95% range {percent(ci[0])}-{percent(ci[1])}" if ci else ""
        n = f"{r['bayes_ceiling_n']} " if r.get("bayes_ceiling_n") else ""
        lines.append(f"  reward    validation accuracy {percent(r.get('val_accuracy'))} (Bayes ceiling of the same "
                     f"{n}validation labels {percent(r.get('bayes_ceiling'))}{spread}), task-reward accuracy "
                     f"{percent(r.get('gt_accuracy'))}, return Spearman {number(r.get('return_spearman'))}")
        routing = r.get("routing")
        if routing:
            util = ", ".join(f"{u:.2f}" for u in routing.get("utilization") or [])
            mi = number(routing.get("mutual_information"))
            lines.append(f"  routing   expert load [{util}], mutual information {mi}, AMI with annotator type "
                         f"{number(routing.get('ami_type'))}")
        members = r.get("annotators")
        if members:
            lines.append(f"  members   AMI(argmax membership, annotator type) {number(members.get('ami_type'))}, "
                         f"confident {percent(members.get('confident_share'))}, annotators per expert "
                         f"{members.get('expert_annotators')}; accuracy with the population mixture "
                         f"{percent(members.get('population_accuracy'))}")
    if result.get("relabel"):
        f = result["relabel"]
        lines.append(f"  relabel   Spearman with the true reward: per step {number(f.get('spearman_step'))}, "
                     f"per episode return {number(f.get('spearman_return'))}")
    if "eval" in result:
        e = result["eval"]
        lo, hi = e.get("ci95", [float("nan"), float("nan")])
        name = METRIC_NAMES.get(e["metric"], e["metric"])
        lines.append(f"  policy    {name} {e['score']:.1f} (95% CI {lo:.1f}-{hi:.1f}) over {e['episodes']} episodes"
                     f" [final evaluation]")
        if reference is not None:
            where = "lies above" if lo > reference else "lies below" if hi < reference else "includes"
            lines.append(f"            its 95% CI {where} the behaviour data's {reference:.1f}")
        best = e.get("best")
        if best:
            lines.append(f"            best periodic evaluation {best.get('score', float('nan')):.1f} at step "
                         f"{best.get('step')} (optimistic: chosen after the fact)")
    if "stages" in result:
        total = sum(s["seconds"] for s in result["stages"].values())
        order = {name: i for i, name in enumerate(STAGES)}
        stages = sorted(result["stages"].items(), key=lambda kv: order.get(kv[0], len(order)))
        lines.append(f"  time      {total / 60:.1f} min in stages " +
                     ", ".join(f"{k} {v['seconds']:.0f}s" for k, v in stages))
    return "\n".join(lines)


