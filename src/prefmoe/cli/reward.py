"""`prefmoe reward`: train a reward model on a preference pool into a run directory, and evaluate one."""

from __future__ import annotations

import argparse
import os
from typing import Any

from prefmoe.atomic import json_text
from prefmoe.cli.config_flags import FLAGS_KEY, add_config_flags, flag_values
from prefmoe.cli.dataset_arg import open_dataset
from prefmoe.cli.logging_args import add_logging_arguments, wandb_run
from prefmoe.cli.progress import resume_hint, show_bars
from prefmoe.cli.run_arg import reward_run
from prefmoe.cli.threads import THREADS_HELP, set_threads
from prefmoe.display import number
from prefmoe.errors import PrefMoEError


def register(sub: argparse._SubParsersAction) -> None:
    from prefmoe.models.config import MODEL_PRESETS, ModelConfig
    from prefmoe.models.registry import model_names
    from prefmoe.training.config import TrainConfig
    from prefmoe.training.rime import RimeConfig

    p = sub.add_parser("reward", help="reward models: train on a preference pool, evaluate a run")
    reward_sub = p.add_subparsers(dest="reward_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: p.print_help() or 0)

    tr = reward_sub.add_parser(
        "train", help="train a reward model (rerunning on an existing RUN resumes it or reports it finished)",
        description="Train a reward model on a preference pool. The model and training flags override the "
                    "preset's value of their config field (ModelConfig, TrainConfig, RimeConfig); unset, the preset's "
                    "value (or the model's own default) is kept.")
    tr.add_argument("--dataset", required=True, metavar="PATH|TASK", help="the offline dataset the pool indexes")
    tr.add_argument("--labels", required=True, metavar="POOL", help="preference pool file")
    tr.add_argument("--model", required=True, help=f"registered reward model: {', '.join(model_names())}")
    tr.add_argument("--out", required=True, metavar="RUN", help="run directory (created; an existing one resumes)")
    tr.add_argument("--preset", default="cpu", choices=tuple(MODEL_PRESETS),
                    help="model and training preset (default cpu)")
    tr.add_argument("--seed", type=int, default=0, help="seed of initialization, split and shuffling (default 0)")
    tr.add_argument("--device", default="auto", help="auto (cuda when available), cpu or cuda")
    tr.add_argument("--threads", type=int, metavar="N", help=f"{THREADS_HELP}; recorded in config.json")
    # the membership table's size comes from the pool's annotators
    add_config_flags(tr.add_argument_group("model (ModelConfig)"), ModelConfig, skip=SET_BY_THE_RUN,
                     metavar={"experts": "K", "balance_coef": "L"})
    add_config_flags(tr.add_argument_group("training (TrainConfig)"), TrainConfig)
    add_config_flags(tr.add_argument_group("RIME's label filter (RimeConfig; the rime model only)"), RimeConfig,
                     prefix="rime_")
    add_logging_arguments(tr, "also log every epoch's metrics to RUN/tensorboard")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument("--json", action="store_true", help="print the summary as JSON")
    tr.set_defaults(func=run_train)

    ev = reward_sub.add_parser("eval", help="accuracy, ground-truth accuracy, return correlation, routing of a run")
    ev.add_argument("run", metavar="RUN", help="a run directory written by `reward train`")
    ev.add_argument("--labels", required=True, metavar="POOL",
                    help="pool to evaluate on (the run's own pool: its validation split only)")
    ev.add_argument("--dataset", metavar="PATH|TASK", help="dataset (default: the one the run trained on)")
    ev.add_argument("--checkpoint", default="best", choices=("best", "last"), help="which checkpoint (default best)")
    ev.add_argument("--shuffles", type=int, default=200, help="permutations of the AMI null (default 200)")
    ev.add_argument("--device", default="cpu", help="auto, cpu or cuda (default cpu)")
    ev.add_argument("--json", action="store_true", help="print the metrics as JSON")
    ev.set_defaults(func=run_eval)

    from prefmoe.cli import reward_inspect

    reward_inspect.register(reward_sub)




SET_BY_THE_RUN = ("annotators",)
"""ModelConfig fields without a flag: `train_reward_model` sets them from the pool."""


def run_train(args: argparse.Namespace) -> int:
    from prefmoe.models.config import ModelConfig
    from prefmoe.training.config import TrainConfig
    from prefmoe.training.rime import RimeConfig
    from prefmoe.training.run import train_reward_model
    from prefmoe.training.run_dir import RunDir

    # the configs are built (and checked) before anything is written; an invalid value names its flag
    model_overrides, train_overrides = flag_values(args, ModelConfig), flag_values(args, TrainConfig)
    filter_overrides = flag_values(args, RimeConfig)
    set_threads(args.threads)
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise PrefMoEError(f"{args.out}: exists and is not a run directory")
    dataset = open_dataset(args.dataset)
    wandb_config = {k: v for k, v in vars(args).items() if k not in ("func", "json", "quiet", FLAGS_KEY)}
    with resume_hint(lambda: RunDir(args.out).resume_point()), wandb_run(args, args.out, wandb_config) as wandb:
        result = train_reward_model(
            dataset, args.labels, model=args.model, preset=args.preset, out=args.out, seed=args.seed,
            model_overrides=model_overrides, train_overrides=train_overrides, device=args.device,
            progress=show_bars(args.quiet), tensorboard=args.tensorboard, filter_overrides=filter_overrides,
            wandb=wandb,
        )
    s = result.summary
    if args.json:
        print(json_text({"run": str(result.path), "already_finished": result.already_finished,
                         "resumed": result.resumed, **s}), end="")
        return 0
    state = "already finished" if result.already_finished else ("resumed and finished" if result.resumed
                                                                 else "finished")
    print(f"{result.path}: {state} after {s['epochs_completed']} epochs"
          f"{' (early stop)' if s['stopped_early'] else ''}; best epoch {s['best_epoch']}: "
          f"val loss {number(s['best_val_loss'])}, val accuracy {number(s['best_val_accuracy'])}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from prefmoe.prefs.pool import PreferencePool
    from prefmoe.training.metrics import evaluate_reward_model
    from prefmoe.training.run import load_reward_model
    from prefmoe.training.run_dir import RunDir

    if args.shuffles < 0:
        raise PrefMoEError(f"--shuffles must be non-negative, got {args.shuffles}")
    args.run = reward_run(args.run)
    trained_on = RunDir(args.run).read_config().get("dataset")
    dataset = open_dataset(args.dataset if args.dataset is not None else str(trained_on))
    model, config = load_reward_model(args.run, checkpoint=args.checkpoint, device=args.device, dataset=dataset)
    pool = PreferencePool.load(args.labels, dataset)
    metrics = evaluate_reward_model(model, config, dataset, pool, n_shuffles=args.shuffles)
    metrics["run"] = str(args.run)
    if args.json:
        print(json_text(metrics), end="")
        return 0
    print(format_metrics(metrics))
    return 0


def ceiling_text(m: dict[str, Any]) -> str:
    """The Bayes ceiling of the evaluated labels, named as the expectation it is, with its 95% range."""
    ci = m.get("bayes_ceiling_ci95")
    if m.get("bayes_ceiling") is None or not ci:
        return f"Bayes ceiling {number(m.get('bayes_ceiling'))}"
    return (f"Bayes ceiling {number(m['bayes_ceiling'])} (expected on these {m['bayes_ceiling_n']} labels; 95% range "
            f"{number(ci[0])}-{number(ci[1])}, so a small split can exceed the expectation by chance)")


def format_metrics(m: dict[str, Any]) -> str:
    f = number

    lines = [
        f"run {m['run']} ({m['model']}) on {m['pool']} [{m['split']}: {m['n_labels']} labels, "
        f"{m['n_non_tie']} non-tie]",
        f"  val loss {f(m['val_loss'])}   val accuracy {f(m['val_accuracy'])}   {ceiling_text(m)}",
        f"  gt accuracy {f(m['gt_accuracy'])} (n={m['n_gt']})   return Spearman {f(m['return_spearman'])} "
        f"(n={m['n_segments']} segments)",
    ]
    r = m.get("routing")
    if r is not None:
        lines.append(f"  routing: utilization {' '.join(number(u) for u in r['utilization'])}   "
                     f"entropy {number(r['entropy'])}   mutual information {number(r['mutual_information'])}")
        for name in ("type", "annotator", "corrupted"):
            null = r.get(f"ami_{name}_null")
            extra = "" if null is None else (f" (null mean {number(null['null_mean'])}, "
                                             f"p95 {number(null['null_p95'])}, p={number(null['p_value'])})")
            lines.append(f"  AMI(expert, {name}) {f(r.get(f'ami_{name}'))}{extra}")
        if "expert_correlation" in r:
            grads = r.get("gradient_norms") or {}
            lines.append(f"  router: context spread {f(r.get('context_spread'))}   gate entropy "
                         f"{f(r.get('gate_entropy'))} (mean gate {f(r.get('mean_gate_entropy'))})   expert "
                         f"correlation {f(r.get('expert_correlation'))}   expert spread {f(r.get('expert_spread'))}"
                         f"   gradient router / experts {f(grads.get('router_to_experts'))}")
    a = m.get("annotators")
    if a is not None:
        null = a.get("ami_type_null")
        extra = "" if null is None else f" (null p95 {number(null['null_p95'])}, p={number(null['p_value'])})"
        lines.append(f"  annotators: {a['n_annotators']} in the membership table; AMI(argmax membership, type) "
                     f"{f(a['ami_type'])}{extra}; confident {f(a['confident_share'])}; annotators per expert "
                     f"{a['expert_annotators']}")
        if a.get("ami_type_ceiling") is not None:
            lines.append(f"  the labels tell apart the type groups {a['type_groups']}: AMI ceiling "
                         f"{f(a['ami_type_ceiling'])}, AMI(argmax membership, group) {f(a.get('ami_group'))}")
        lines.append(f"  accuracy with each label's annotator {f(m['val_accuracy'])}, with the population mixture "
                     f"{f(a['population_accuracy'])}")
        for name, r in a["rewards"].items():
            lines.append(f"  reward {name}: gt accuracy {f(r['gt_accuracy'])}   return Spearman "
                         f"{f(r['return_spearman'])}")
    return "\n".join(lines)
