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

Several seeds of one cell (`train_policies`, `prefmoe policy train --seeds 0 1 2`) train in one process as one
batched model (prefmoe.rl.multiseed), each still written to its own run directory of the layout above.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from prefmoe.atomic import read_json, write_json
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.summary import infer_task
from prefmoe.device import resolve_device
from prefmoe.envs.tasks import TaskSpec, get_task, tasks_of_env
from prefmoe.errors import PrefMoEError
from prefmoe.result_dict import ResultDict
from prefmoe.rl.algorithm import OfflineAlgorithm, make_algorithm
from prefmoe.rl.config import IQLConfig, resolve_config
from prefmoe.rl.evaluate import EpisodeCallback, evaluate_policy
from prefmoe.rl.multiseed import StackedIQL
from prefmoe.rl.networks import GaussianActor
from prefmoe.rl.replay import Batch, TransitionBuffer, observation_stats
from prefmoe.rl.reward_scaling import fit_reward_scaling
from prefmoe.run_folder import CONFIG, RunFolder
from prefmoe.training.scalar_log import ScalarWriter, WandbRun, open_scalar_writer

RESULT = "result.json"
CHECKPOINT = "checkpoints/latest"
POLICY = "policy"
EVAL_COLUMNS = ("eval/score", "eval/return_mean", "eval/episodes")


class PolicyRunDir(RunFolder):
    """A policy run's config.json and metrics.csv: the same run is the same IQL config (device and compilation may
    change between sessions: a resumed run is then equal within float tolerance, not bitwise) on the same data."""

    identity = ("config", "dataset_fingerprint")
    ignore = frozenset({"config.device", "config.compile"})

    def defaults(self) -> dict[str, Any]:
        return {"config": dataclasses.asdict(IQLConfig())}

    def read_config(self) -> dict[str, Any]:
        if not self.config_path.exists():
            raise PrefMoEError(f"{self.path}: not a policy run (no {CONFIG})")
        doc = super().read_config()
        if not isinstance(doc.get("config"), dict) or not isinstance(doc["config"].get("steps"), int) \
                or not isinstance(doc.get("task"), str):
            raise PrefMoEError(f"{self.path}: not a policy run (its {CONFIG} holds no IQL config and task)")
        return doc


class PolicyResult(ResultDict):
    """result.json of a policy run (or the state of an interrupted one), with a one-line repr."""

    def headline(self) -> str:
        if self.get("state") == "interrupted":
            return f"interrupted at step {self['step']} of {self['steps']}"
        if self.get("score") is None:
            return f"{self['algo']} on {self['task']}, {self['step']} updates, no final evaluation"
        lo, hi = self["ci95"]
        text = (f"{self['algo']} on {self['task']} after {self['step']} updates: {self['metric']} "
                f"{self['score']:.1f} (95% CI {lo:.1f}-{hi:.1f}) over {self['episodes']} episodes, "
                f"return mean {self['return_mean']:.1f}")
        best = self.get("best")
        if best:
            text += f"; best evaluation (optimistic) {best['score']:.1f} at step {best['step']}"
        return text


def dataset_task(dataset: OfflineDataset, task: str | None = None) -> TaskSpec:
    """The task of a dataset: `task` if given, else `data.summary.infer_task` (metadata `task`, the file's name,
    plain or cache-keyed, or an env id that names a task), else the one task of the dataset's env id.

    An env id shared by several tasks (Hopper-v5: medium-replay and medium-expert) is refused rather than guessed:
    their IQL settings differ (`rl.config.TASK_SETTINGS`), so the wrong one would change the policy's training.
    """
    if task is not None:
        return get_task(task)
    found = infer_task(dataset)
    if found is not None:
        return found
    same_env = tasks_of_env(dataset.env_id)
    if len(same_env) == 1:
        return same_env[0]
    if same_env:
        raise PrefMoEError(f"{dataset.source}: env_id {dataset.env_id!r} is the env of several tasks "
                           f"({', '.join(t.name for t in same_env)}) and the file names none; pass --task")
    raise PrefMoEError(
        f"{dataset.source}: cannot tell the task (no metadata 'task', env_id {dataset.env_id!r} unknown); pass --task"
    )


def read_run_config(run_dir: str | Path) -> dict[str, Any]:
    """config.json of a policy run; a folder without one, or with another kind of run's, raises naming it."""
    return PolicyRunDir(run_dir).read_config()


def run_status(run_dir: str | Path) -> dict[str, Any]:
    """{"state": "finished" | "interrupted" | "new", "step": k, "steps": N} of a run directory; an interrupted one
    also says how long it has trained up to its checkpoint ("wall_s": seconds over its sessions, 0 where the
    checkpoint predates the clock)."""
    run_dir = Path(run_dir)
    if (run_dir / RESULT).exists():
        result = read_json(run_dir / RESULT)
        return {"state": "finished", "step": result.get("step"), "steps": result.get("step")}
    if (run_dir / CONFIG).exists():
        steps = read_run_config(run_dir)["config"]["steps"]
        step, wall_s = 0, 0.0
        if checkpoint_exists(run_dir / CHECKPOINT):
            meta = read_json(run_dir / (CHECKPOINT + ".json")).get("meta")
            if not isinstance(meta, dict) or not isinstance(meta.get("step"), int):
                raise PrefMoEError(f"{run_dir / CHECKPOINT}.json: corrupt checkpoint (no step)")
            step, wall_s = meta["step"], float(meta.get("wall_s", 0.0))
        return {"state": "interrupted", "step": step, "steps": steps, "wall_s": wall_s}
    return {"state": "new", "step": 0, "steps": None}


def train_policy(dataset: OfflineDataset, run_dir: str | Path, config: IQLConfig, task: TaskSpec | None = None,
                 progress: bool = True, stop_after: int | None = None, eval_max_steps: int | None = None, *,
                 log: Callable[[str], None] | None = None, tensorboard: bool = False,
                 wandb: WandbRun | None = None) -> PolicyResult:
    """Train (or resume, or just report) the run in `run_dir`; returns result.json's content.

    `progress` draws a bar on stderr; `log` gets a line when the update is compiled and at every evaluation;
    `tensorboard` also logs the metrics.csv rows to `run_dir/tensorboard`, `wandb` to that W&B run
    (prefmoe.training.scalar_log). `stop_after` ends the call after that many updates without a final checkpoint,
    as a kill would (tests); `eval_max_steps` caps evaluation episodes (tests). A finished run is returned as it is.
    """
    return train_policies(dataset, [run_dir], [config], task, progress, stop_after, eval_max_steps, log=log,
                          tensorboard=tensorboard, wandb=wandb)[0]


def seed_run_dirs(out: str | Path, seeds: Sequence[int]) -> list[Path]:
    """The run directories of several seeds under one folder: OUT/seed0, OUT/seed1, ..."""
    return [Path(out) / f"seed{seed}" for seed in seeds]


def train_policies(dataset: OfflineDataset, run_dirs: Sequence[str | Path], configs: Sequence[IQLConfig],
                   task: TaskSpec | None = None, progress: bool = True, stop_after: int | None = None,
                   eval_max_steps: int | None = None, *, log: Callable[[str], None] | None = None,
                   tensorboard: bool = False, wandb: WandbRun | None = None) -> list[PolicyResult]:
    """train_policy for several runs of one cell (configs that differ only in `seed`), trained in this process as
    one batched model (prefmoe.rl.multiseed); returns each run's result (or interrupted status), in order.

    Every run directory is a normal single-seed run (the files of the module docstring, the same checkpoint
    format; `prefmoe policy eval` reads it, and train_policy can resume it alone), trained as the separate run with
    its seed would be up to floating-point reassociation: the same initial networks, batches and evaluation
    episodes. Finished runs are returned as they are; the others resume together from their checkpoints, which
    must be at the same step. BC runs (no batched form; they are cheap) are trained one after another. With
    several runs, each logs to W&B under the prefix `seed<N>/`.
    """
    report = _Report(log or (lambda _msg: None), tensorboard, wandb)
    run_dirs = [Path(d) for d in run_dirs]
    task = task or dataset_task(dataset)
    configs = [resolve_config(c, task) for c in configs]
    _check_one_cell(run_dirs, configs)
    if len(configs) > 1 and configs[0].algo != "iql":
        return [train_policies(dataset, [d], [c], task, progress, stop_after, eval_max_steps, log=log,
                               tensorboard=tensorboard, wandb=_seed_wandb(wandb, c.seed))[0]
                for d, c in zip(run_dirs, configs, strict=True)]
    results: dict[int, dict[str, Any]] = {}
    for i, (run_dir, config) in enumerate(zip(run_dirs, configs, strict=True)):
        if (run_dir / RESULT).exists():
            PolicyRunDir(run_dir).check_same_run(_identity(config, dataset))
            results[i] = PolicyResult(read_json(run_dir / RESULT))
    todo = [i for i in range(len(run_dirs)) if i not in results]
    if todo:
        trained = _train([run_dirs[i] for i in todo], [configs[i] for i in todo], dataset, task, progress,
                         stop_after, eval_max_steps, report)
        results.update(zip(todo, trained, strict=True))
    return [results[i] for i in range(len(run_dirs))]


class _Run:
    """One run directory in training: its config, its algorithm (or member), sampling generator, rows, evaluations."""

    def __init__(self, run_dir: Path, config: IQLConfig, dataset: OfflineDataset, device: torch.device,
                 obs_mean: np.ndarray, obs_std: np.ndarray) -> None:
        self.dir, self.config, self.folder = run_dir, config, PolicyRunDir(run_dir)
        init_seed, sample_seed = (int(s.generate_state(1)[0]) for s in np.random.SeedSequence(config.seed).spawn(2))
        self.sample_gen = torch.Generator(device=device).manual_seed(sample_seed)
        self.algo = make_algorithm(config, dataset.obs_dim, dataset.act_dim, torch.Generator().manual_seed(init_seed),
                                   device)
        self.algo.actor.obs_mean.copy_(torch.from_numpy(obs_mean))
        self.algo.actor.obs_std.copy_(torch.from_numpy(obs_std))
        self.evals: list[dict[str, Any]] = []
        self.step = 0
        self.wall_s = 0.0
        """Seconds the run trained in earlier processes, up to its checkpoint (0 for checkpoints without a clock)."""
        if checkpoint_exists(run_dir / CHECKPOINT):
            state, meta = load_checkpoint(run_dir / CHECKPOINT)
            self.algo.load_state_dict(state["algo"])
            self.sample_gen.set_state(state["generator"])
            self.step, self.evals = int(meta["step"]), list(meta["evals"])
            self.wall_s = float(meta.get("wall_s", 0.0))
        self.folder.truncate_metrics(self.step)  # rows after the checkpoint (or a kill before it) are trained again


class _Single:
    """One run's algorithm behind StackedIQL's interface (one member)."""

    def __init__(self, algo: OfflineAlgorithm) -> None:
        self.algo = algo
        self.optimizer = algo.optimizer  # type: ignore[attr-defined]

    def update(self, batch: Batch, step: int) -> torch.Tensor:
        return self.algo.update(batch, step).unsqueeze(0)

    def actor(self, member: int) -> GaussianActor:
        return self.algo.actor

    def member_state_dict(self, member: int) -> dict[str, Any]:
        return self.algo.state_dict()


@dataclass(frozen=True)
class _Report:
    """What a training call reports besides its files: lines for the user, scalars for TensorBoard / W&B."""

    log: Callable[[str], None]
    tensorboard: bool
    wandb: WandbRun | None

    def writer(self, run_dir: Path, seed: int, several: bool) -> ScalarWriter | None:
        return open_scalar_writer(run_dir, self.tensorboard, _seed_wandb(self.wandb, seed) if several else self.wandb)


def _seed_wandb(wandb: WandbRun | None, seed: int) -> WandbRun | None:
    """The W&B run of one seed among several trained by one call: its tags under `seed<N>/`."""
    return None if wandb is None else wandb.scoped(f"seed{seed}/")


def _train(run_dirs: list[Path], configs: list[IQLConfig], dataset: OfflineDataset, task: TaskSpec, progress: bool,
           stop_after: int | None, eval_max_steps: int | None, report: _Report) -> list[PolicyResult]:
    config = configs[0]  # every setting but the seed is shared
    device = resolve_device(config.device)
    scaling = fit_reward_scaling(config.reward_scaling, dataset, task)
    obs_mean, obs_std = observation_stats(dataset, config.normalize_states)
    for run_dir, c in zip(run_dirs, configs, strict=True):
        PolicyRunDir(run_dir).claim({
            **_identity(c, dataset), "task": task.name, "dataset": dataset.source, "reward_scaling": scaling.to_json(),
            "n_transitions": dataset.n_transitions, "obs_dim": dataset.obs_dim, "act_dim": dataset.act_dim,
        })

    buffer = TransitionBuffer.from_dataset(dataset, scaling.apply(dataset.rewards), obs_mean, obs_std, device)
    runs = [_Run(d, c, dataset, device, obs_mean, obs_std) for d, c in zip(run_dirs, configs, strict=True)]
    if len({r.step for r in runs}) > 1:
        raise PrefMoEError("the runs " + ", ".join(f"{r.dir} (step {r.step})" for r in runs)
                           + " stopped at different steps; resume them one at a time (--seed) or use a new --out")
    step = runs[0].step
    algo = _Single(runs[0].algo) if len(runs) == 1 else StackedIQL([r.algo for r in runs])
    generators = [r.sample_gen for r in runs]
    metric_names = runs[0].algo.metric_names
    columns = ["step", "kind", "wall_s", "updates_per_s", *metric_names, "charts/actor_lr", *EVAL_COLUMNS]
    writers = [report.writer(r.dir, r.config.seed, len(runs) > 1) for r in runs]

    def add_row(i: int, row: dict[str, Any]) -> None:
        runs[i].folder.append_metrics(row, columns)
        writer = writers[i]
        if writer is not None:
            for key, value in row.items():
                if key not in ("step", "kind", "wall_s") and value is not None:
                    writer.add_scalar(key if "/" in key else f"charts/{key}", value, row["step"])
            writer.flush()

    def wall(now: float | None = None) -> float:
        """The run's training clock at `now` (default: this moment): this process's seconds plus those of the
        sessions its checkpoint continues."""
        return round(wall0 + (time.perf_counter() if now is None else now) - t0, 3)

    def save_state() -> None:
        for i, run in enumerate(runs):
            save_checkpoint(run.dir / CHECKPOINT, {"algo": algo.member_state_dict(i), "generator": run.sample_gen
                                                   .get_state()},
                            meta={"step": step, "evals": run.evals, "algo": config.algo, "task": task.name,
                                  "wall_s": wall()})

    def evaluate(i: int, n_episodes: int, kind: str) -> dict[str, Any]:
        run = runs[i]
        result = evaluate_policy(algo.actor(i), task, n_episodes, run.config.seed, eval_max_steps).summary(task)
        result["step"] = step
        add_row(i, {"step": step, "kind": kind, "wall_s": wall(),
                    "eval/score": result["score"], "eval/return_mean": result["return_mean"],
                    "eval/episodes": result["episodes"]})
        report.log(f"{run.dir}: step {step} of {config.steps}, {'final ' if kind == 'final' else ''}evaluation: "
                   f"{task.metric.replace('_', ' ')} {result['score']:.1f} over {result['episodes']} episodes")
        return result

    t0, wall0 = time.perf_counter(), runs[0].wall_s
    acc = torch.zeros(len(runs), len(metric_names), device=device)
    n_acc, t_log = 0, time.perf_counter()
    end = config.steps if stop_after is None else min(config.steps, step + stop_after)
    desc = f"{config.algo} {task.name}" + (f" x{len(runs)} seeds" if len(runs) > 1 else "")
    bar = tqdm(total=config.steps, initial=step, desc=desc, file=sys.stderr, disable=not progress, dynamic_ncols=True)
    compiling = config.compile and config.algo == "iql" and step < end
    if compiling:  # the first update compiles (10-60 s on CPU): say so instead of sitting at 0
        report.log(f"{desc}: compiling the update with torch.compile (once per process, 10-60 s on CPU)")
        bar.set_description(f"{desc} (compiling the update)")
    try:
        while step < end:
            batch = (buffer.sample(config.batch_size, generators[0]) if len(runs) == 1
                     else buffer.sample_members(config.batch_size, generators))
            t_update = time.perf_counter()
            acc += algo.update(batch, step)
            if compiling:
                compiling = False
                report.log(f"{desc}: update compiled in {time.perf_counter() - t_update:.1f} s")
                bar.set_description(desc)
            step += 1
            n_acc += 1
            bar.update(1)
            if step % config.log_every == 0 or step == config.steps:
                now = time.perf_counter()
                means = (acc / n_acc).tolist()
                for i, member_means in enumerate(means):
                    row = {"step": step, "kind": "train", "wall_s": wall(now),
                           "updates_per_s": round(n_acc / max(now - t_log, 1e-9), 1),
                           "charts/actor_lr": algo.optimizer.param_groups[-1]["lr"]}
                    row.update(dict(zip(metric_names, member_means, strict=True)))
                    add_row(i, row)
                bar.set_postfix({k.split("/")[-1]: f"{v:.3g}" for k, v in zip(metric_names[:3], means[0],
                                                                           strict=False)})
                acc.zero_()
                n_acc, t_log = 0, now
            periodic = config.eval_every > 0 and config.eval_episodes > 0 and step % config.eval_every == 0
            if periodic and step < config.steps:
                bar.set_description(f"{desc} evaluating")
                for i, run in enumerate(runs):
                    result = evaluate(i, config.eval_episodes, "eval")
                    run.evals.append({"step": step, "score": result["score"], "episodes": result["episodes"]})
                bar.set_description(f"{desc} eval {result['score']:.1f}")
            if (periodic or step % config.checkpoint_every == 0) and step < config.steps:
                save_state()
    except BaseException:  # Ctrl-C, an error: what the writers hold is flushed
        _close(writers)
        raise
    finally:
        bar.close()
    if step < config.steps:
        _close(writers)
        return [PolicyResult({"state": "interrupted", "step": step, "steps": config.steps}) for _ in runs]

    save_state()
    results = []
    for i, run in enumerate(runs):
        save_policy(run.dir / POLICY, algo.actor(i), {"task": task.name, "algo": config.algo, "step": step})
        if config.final_eval_episodes > 0:
            report.log(f"{run.dir}: evaluating the final policy over {config.final_eval_episodes} episodes")
        final = evaluate(i, config.final_eval_episodes, "final") if config.final_eval_episodes > 0 else None
        evals_all = run.evals + ([{"step": step, "score": final["score"], "episodes": final["episodes"],
                                   "final": True}] if final else [])
        result = dict(final or {"task": task.name, "metric": task.metric, "score": None, "episodes": 0})
        result.update({"step": step, "algo": config.algo, "evaluations": evals_all, "best": _best(evals_all),
                       "reward_scaling": scaling.to_json(), "dataset": dataset.source})
        write_json(run.dir / RESULT, result)
        results.append(PolicyResult(result))
    _close(writers)
    return results


def _close(writers: Sequence[ScalarWriter | None]) -> None:
    for writer in writers:
        if writer is not None:
            writer.close()


def _check_one_cell(run_dirs: list[Path], configs: list[IQLConfig]) -> None:
    if not configs or len(run_dirs) != len(configs):
        raise PrefMoEError(f"train_policies: {len(run_dirs)} run directories for {len(configs)} configs")
    if len({d.resolve() for d in run_dirs}) != len(run_dirs):
        raise PrefMoEError("train_policies: the same run directory twice (" + ", ".join(map(str, run_dirs)) + ")")
    seeds = [c.seed for c in configs]
    if len(set(seeds)) != len(seeds):
        raise PrefMoEError(f"the seeds {seeds} repeat a seed; give each run its own")
    shared = [{k: v for k, v in c.to_dict().items() if k != "seed"} for c in configs]
    diff = sorted(k for k in shared[0] if any(s[k] != shared[0][k] for s in shared))
    if diff:
        raise PrefMoEError(f"runs trained together may differ only in their seed, not in {', '.join(diff)}")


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
    read_run_config(run_dir)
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


def evaluate_run(run_dir: str | Path, episodes: int | None = None, eval_max_steps: int | None = None,
                 on_start: Callable[[int, TaskSpec], None] | None = None,
                 on_episode: EpisodeCallback | None = None) -> PolicyResult:
    """Re-evaluate a finished run's final policy on its evaluation seeds; `best` comes from the run's record.

    `on_start(episodes, task)` is called before the first episode, `on_episode(i, return)` after each (progress).
    """
    run_dir = Path(run_dir)
    actor, meta = load_policy(run_dir)
    doc = read_run_config(run_dir)
    config = IQLConfig.from_dict(doc["config"])
    task = get_task(doc["task"])
    n = config.final_eval_episodes if episodes is None else episodes
    if on_start is not None:
        on_start(n, task)
    result = PolicyResult(evaluate_policy(actor, task, n, config.seed, eval_max_steps, on_episode).summary(task))
    recorded = read_json(run_dir / RESULT) if (run_dir / RESULT).exists() else {}
    result.update({"step": meta["step"], "algo": meta["algo"], "best": recorded.get("best"),
                   "evaluations": recorded.get("evaluations", [])})
    return result


def resume_point(run_dir: str | Path) -> str:
    """Where rerunning the training of `run_dir` starts: its latest checkpoint's step, in words."""
    status = run_status(run_dir)
    if status["state"] == "finished":
        return "the finished run (nothing left to train)"
    if status["step"] == 0:
        return f"the start (no checkpoint in {run_dir} yet)"
    return f"step {status['step']} of {status['steps']} (its latest checkpoint, {Path(run_dir) / CHECKPOINT})"


def _identity(config: IQLConfig, dataset: OfflineDataset) -> dict[str, Any]:
    """The config.json entries that identify a policy run (PolicyRunDir.identity)."""
    return {"config": config.to_dict(), "dataset_fingerprint": dataset.fingerprint()}
