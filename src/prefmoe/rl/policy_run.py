"""A policy-training run directory: train (or resume) IQL / BC on a dataset, evaluate, and report.

Layout of RUN:
  config.json           resolved IQLConfig, task, dataset (path, fingerprint), reward scaling, observation stats
  metrics.csv           one row per `log_every` updates (mean losses) and one per evaluation
  checkpoints/latest.*  resumable state: networks, optimizer, sampling-RNG state, step, evaluations so far
  policy.*              the final actor with its observation normalizer (what `prefmoe policy eval` loads)
  result.json           the final evaluation (the reported score), the best periodic one (marked), all of them
A run killed at any point resumes from its latest checkpoint; the resumed run is bit-identical to an
uninterrupted one on the same device and thread count (the sampling generator, optimizer and schedule are
restored, evaluation seeds are fixed).
"""

from __future__ import annotations

import csv
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from prefmoe.atomic import write_json, write_text
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.device import resolve_device
from prefmoe.envs.tasks import TASKS, TaskSpec, get_task
from prefmoe.errors import PrefMoEError
from prefmoe.rl.algorithm import make_algorithm
from prefmoe.rl.config import IQLConfig, resolve_config
from prefmoe.rl.evaluate import evaluate_policy
from prefmoe.rl.networks import GaussianActor
from prefmoe.rl.replay import TransitionBuffer, observation_stats
from prefmoe.rl.reward_scaling import fit_reward_scaling

CONFIG = "config.json"
METRICS = "metrics.csv"
RESULT = "result.json"
CHECKPOINT = "checkpoints/latest"
POLICY = "policy"
EVAL_COLUMNS = ("eval/score", "eval/return_mean", "eval/episodes")


def dataset_task(dataset: OfflineDataset, task: str | None = None) -> TaskSpec:
    """The task of a dataset: `task` if given, else metadata `task`, the file's name, or metadata `env_id`.

    An env id shared by several tasks (Hopper-v5) picks the first registered one; they share the reference
    scores, horizon and IQL defaults, so the choice does not change training or scores.
    """
    if task is not None:
        return get_task(task)
    candidates = [dataset.metadata.get("task"), Path(dataset.source).stem, dataset.env_id]
    for name in candidates:
        if not name:
            continue
        try:
            return get_task(str(name))
        except PrefMoEError:
            pass
    for spec in TASKS.values():
        if dataset.env_id and spec.env_id.lower() == dataset.env_id.lower():
            return spec
    raise PrefMoEError(
        f"{dataset.source}: cannot tell the task (no metadata 'task', env_id {dataset.env_id!r} unknown); pass --task"
    )


def run_status(run_dir: str | Path) -> dict[str, Any]:
    """{"state": "finished" | "interrupted" | "new", "step": k, "steps": N} of a run directory."""
    run_dir = Path(run_dir)
    if (run_dir / RESULT).exists():
        result = json.loads((run_dir / RESULT).read_text())
        return {"state": "finished", "step": result.get("step"), "steps": result.get("step")}
    if (run_dir / CONFIG).exists():
        steps = json.loads((run_dir / CONFIG).read_text())["config"]["steps"]
        step = 0
        if checkpoint_exists(run_dir / CHECKPOINT):
            step = int(json.loads((run_dir / (CHECKPOINT + ".json")).read_text())["meta"]["step"])
        return {"state": "interrupted", "step": step, "steps": steps}
    return {"state": "new", "step": 0, "steps": None}


def train_policy(dataset: OfflineDataset, run_dir: str | Path, config: IQLConfig, task: TaskSpec | None = None,
                 progress: bool = True, stop_after: int | None = None,
                 eval_max_steps: int | None = None) -> dict[str, Any]:
    """Train (or resume, or just report) the run in `run_dir`; returns result.json's content.

    `stop_after` ends the call after that many updates without a final checkpoint, as a kill would (tests);
    `eval_max_steps` caps evaluation episodes (tests). A finished run is returned as it is.
    """
    run_dir = Path(run_dir)
    task = task or dataset_task(dataset)
    config = resolve_config(config, task)
    if (run_dir / RESULT).exists():
        _check_same_run(run_dir, config, dataset)
        return json.loads((run_dir / RESULT).read_text())
    device = resolve_device(config.device)
    scaling = fit_reward_scaling(config.reward_scaling, dataset, task)
    obs_mean, obs_std = observation_stats(dataset, config.normalize_states)
    if (run_dir / CONFIG).exists():
        _check_same_run(run_dir, config, dataset)
    else:
        write_json(run_dir / CONFIG, {
            "config": config.to_dict(), "task": task.name, "dataset": dataset.source,
            "dataset_fingerprint": dataset.fingerprint(), "reward_scaling": scaling.to_json(),
            "n_transitions": dataset.n_transitions, "obs_dim": dataset.obs_dim, "act_dim": dataset.act_dim,
        })

    init_seed, sample_seed = (int(s.generate_state(1)[0]) for s in np.random.SeedSequence(config.seed).spawn(2))
    init_gen = torch.Generator().manual_seed(init_seed)
    sample_gen = torch.Generator(device=device).manual_seed(sample_seed)
    buffer = TransitionBuffer.from_dataset(dataset, scaling.apply(dataset.rewards), obs_mean, obs_std, device)
    algo = make_algorithm(config, dataset.obs_dim, dataset.act_dim, init_gen, device)
    algo.actor.obs_mean.copy_(torch.from_numpy(obs_mean))
    algo.actor.obs_std.copy_(torch.from_numpy(obs_std))

    columns = ["step", "kind", "wall_s", "updates_per_s", *algo.metric_names, "charts/actor_lr", *EVAL_COLUMNS]
    rows: list[dict[str, Any]] = []
    evals: list[dict[str, Any]] = []
    step = 0
    if checkpoint_exists(run_dir / CHECKPOINT):
        state, meta = load_checkpoint(run_dir / CHECKPOINT)
        algo.load_state_dict(state["algo"])
        sample_gen.set_state(state["generator"])
        step, evals = int(meta["step"]), list(meta["evals"])
        rows = [r for r in _read_rows(run_dir / METRICS) if int(r["step"]) <= step]

    def save_state() -> None:
        save_checkpoint(run_dir / CHECKPOINT, {"algo": algo.state_dict(), "generator": sample_gen.get_state()},
                        meta={"step": step, "evals": evals, "algo": config.algo, "task": task.name})

    def evaluate(n_episodes: int, kind: str) -> dict[str, Any]:
        result = evaluate_policy(algo.actor, task, n_episodes, config.seed, eval_max_steps).summary(task)
        result["step"] = step
        rows.append({"step": step, "kind": kind, "wall_s": round(time.perf_counter() - t0, 3),
                     "eval/score": result["score"], "eval/return_mean": result["return_mean"],
                     "eval/episodes": result["episodes"]})
        write_text(run_dir / METRICS, _csv(columns, rows))
        return result

    t0 = time.perf_counter()
    acc = torch.zeros(len(algo.metric_names), device=device)
    n_acc, t_log = 0, time.perf_counter()
    end = config.steps if stop_after is None else min(config.steps, step + stop_after)
    bar = tqdm(total=config.steps, initial=step, desc=f"{config.algo} {task.name}", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)
    try:
        while step < end:
            acc += algo.update(buffer.sample(config.batch_size, sample_gen), step)
            step += 1
            n_acc += 1
            bar.update(1)
            if step % config.log_every == 0 or step == config.steps:
                now = time.perf_counter()
                means = (acc / n_acc).tolist()
                row = {"step": step, "kind": "train", "wall_s": round(now - t0, 3),
                       "updates_per_s": round(n_acc / max(now - t_log, 1e-9), 1),
                       "charts/actor_lr": algo.optimizer.param_groups[-1]["lr"]}
                row.update(dict(zip(algo.metric_names, means, strict=True)))
                rows.append(row)
                write_text(run_dir / METRICS, _csv(columns, rows))
                bar.set_postfix({k.split("/")[-1]: f"{v:.3g}" for k, v in zip(algo.metric_names[:3], means,
                                                                           strict=False)})
                acc.zero_()
                n_acc, t_log = 0, now
            periodic = config.eval_every > 0 and config.eval_episodes > 0 and step % config.eval_every == 0
            if periodic and step < config.steps:
                result = evaluate(config.eval_episodes, "eval")
                evals.append({"step": step, "score": result["score"], "episodes": result["episodes"]})
                bar.set_description(f"{config.algo} {task.name} eval {result['score']:.1f}")
            if (periodic or step % config.checkpoint_every == 0) and step < config.steps:
                save_state()
    finally:
        bar.close()
    if step < config.steps:
        return {"state": "interrupted", "step": step, "steps": config.steps}

    save_state()
    save_policy(run_dir / POLICY, algo.actor, {"task": task.name, "algo": config.algo, "step": step})
    final = evaluate(config.final_eval_episodes, "final") if config.final_eval_episodes > 0 else None
    evals_all = evals + ([{"step": step, "score": final["score"], "episodes": final["episodes"], "final": True}]
                         if final else [])
    result = dict(final or {"task": task.name, "metric": task.metric, "score": None, "episodes": 0})
    result.update({"step": step, "algo": config.algo, "evaluations": evals_all, "best": _best(evals_all),
                   "reward_scaling": scaling.to_json(), "dataset": dataset.source})
    write_json(run_dir / RESULT, result)
    return result


def _best(evals: list[dict[str, Any]]) -> dict[str, Any] | None:
    if not evals:
        return None
    best = max(evals, key=lambda e: e["score"])
    return {"score": best["score"], "step": best["step"], "episodes": best["episodes"],
            "note": f"best of {len(evals)} evaluations (optimistic: chosen on the evaluation itself; "
                    "report `score`, the final one)"}


def save_policy(path: Path, actor: GaussianActor, meta: dict[str, Any]) -> None:
    """The actor and its observation normalizer, with what it takes to rebuild it."""
    shape = {"obs_dim": int(actor.obs_mean.shape[0]), "act_dim": int(actor.log_std.shape[0]),
             "hidden_dim": actor.net[0].out_features, "n_hidden": (len(actor.net) - 2) // 2,
             "log_std_min": actor.log_std_min, "log_std_max": actor.log_std_max}
    save_checkpoint(path, {"actor": actor.state_dict()}, meta={**meta, "actor_shape": shape})


def load_policy(run_dir: str | Path, device: torch.device | str = "cpu") -> tuple[GaussianActor, dict[str, Any]]:
    """(actor, meta) of a finished run; an unfinished one raises with how to finish it."""
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG).exists():
        raise PrefMoEError(f"{run_dir}: not a policy run (no {CONFIG})")
    if not checkpoint_exists(run_dir / POLICY):
        status = run_status(run_dir)
        raise PrefMoEError(f"{run_dir}: the run is not finished (step {status['step']} of {status['steps']}); "
                           "rerun `prefmoe policy train` with the same --out to resume it")
    state, meta = load_checkpoint(run_dir / POLICY)
    s = meta["actor_shape"]
    actor = GaussianActor(s["obs_dim"], s["act_dim"], s["hidden_dim"], s["n_hidden"], torch.Generator(),
                          s["log_std_min"], s["log_std_max"])
    actor.load_state_dict(state["actor"])
    return actor.to(device), meta


def evaluate_run(run_dir: str | Path, episodes: int | None = None, eval_max_steps: int | None = None
                 ) -> dict[str, Any]:
    """Re-evaluate a finished run's final policy on its evaluation seeds; `best` comes from the run's record."""
    run_dir = Path(run_dir)
    actor, meta = load_policy(run_dir)
    doc = json.loads((run_dir / CONFIG).read_text())
    config = IQLConfig.from_dict(doc["config"])
    task = get_task(doc["task"])
    n = config.final_eval_episodes if episodes is None else episodes
    result = evaluate_policy(actor, task, n, config.seed, eval_max_steps).summary(task)
    recorded = json.loads((run_dir / RESULT).read_text()) if (run_dir / RESULT).exists() else {}
    result.update({"step": meta["step"], "algo": meta["algo"], "best": recorded.get("best"),
                   "evaluations": recorded.get("evaluations", [])})
    return result


def _check_same_run(run_dir: Path, config: IQLConfig, dataset: OfflineDataset) -> None:
    doc = json.loads((run_dir / CONFIG).read_text())
    if doc.get("dataset_fingerprint") != dataset.fingerprint():
        raise PrefMoEError(f"{run_dir}: holds a run on another dataset ({doc.get('dataset')}); choose another --out")
    stored = doc.get("config", {})
    # The device may change between sessions (a resumed run is then equal within float tolerance, not bitwise).
    diff = sorted(k for k, v in config.to_dict().items() if stored.get(k) != v and k != "device")
    if diff:
        raise PrefMoEError(f"{run_dir}: holds a run with other settings ({', '.join(diff)}); choose another --out")


def _csv(columns: list[str], rows: list[dict[str, Any]]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def _read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [dict(r) for r in csv.DictReader(f)]
