"""Where does a learned reward pay on a MetaWorld dataset, and what does the policy trained on it do?

A MetaWorld dataset of the project's recipe (`data.build_metaworld`) holds scripted episodes whose actions are
replaced by random ones with probability epsilon (graded from 0 to 0.95) and fully random episodes (epsilon 1).
This script splits each relabeled file's steps by phase:
- `approach`: a successful episode's steps before its first success (reaching the object and moving it);
- `success`: a successful episode's steps from its first success on;
- `random`: the fully random episodes that never succeed (one that does counts as approach and success);
- `noisy fail`: the scripted episodes with epsilon below 1 that never succeed.
It prints two tables, each phase's mean z-scored against all kept steps (an episode's first `--skip` steps are left
out, where the start windows of `last` and `window` carry offsets of their own), beside the true reward's: the
per-step reward, and the discounted reward to go (`--gamma`, IQL's 0.99 by default; summed to the episode's end,
so steps late in an episode, most of the success phase, have less of the future to collect). The first says
which steps a reward pays, the second which states it values once what follows is counted. A third splits each phase
of the scripted episodes by the action a step holds (the scripted policy's, or the random one that replaced it): a
reward that pays the random actions more than the scripted ones in the same phase steers an advantage-weighted
actor away from the scripted policy.

`--rollout CELL` (a pipeline cell folder with a finished `policy/`, or a policy run folder) rolls the policy out
for `--episodes` episodes through `rl.evaluate.evaluate_in_env` and prints, per episode, success, the end
effector's start and final position, how far the object is from its target (`obj_to_target`) at the first and last
step, and the mean absolute action over the last 100 steps (near 0: the policy stands still).

`--critics CELL` reads the IQL critics of a cell's last checkpoint (`policy/checkpoints/latest`, which a run trained
on this machine keeps; a policy run folder of `prefmoe policy train` works too) and prints, on the dataset the run
trained on (refused where its fingerprint is not the run's), what its actor was regressed toward: per phase V(s),
the advantage A = min Q_target(s, a) - V(s) and the advantage weight exp(beta A) (clipped as in training); and by
where the action came from (the scripted policy, a random action inside a scripted episode, a fully random episode),
each source's share of the steps beside its share of the summed weight. Behaviour cloning weights every step 1, so a
source whose weight share is below its step share is imitated less than behaviour cloning imitates it; the share of
weights at the clip (`max_weight`) is printed beside.

    .venv/bin/python benchmarks/metaworld_reward_phases.py docs/results/readout-cpu/cells/window-close--*/relabeled.hdf5
    .venv/bin/python benchmarks/metaworld_reward_phases.py \\
        --rollout docs/results/readout-cpu/cells/window-close--mr--s0--e3428e91f2
    .venv/bin/python benchmarks/metaworld_reward_phases.py --critics docs/results/readout-cpu/cells/window-close--*
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from prefmoe.atomic import read_json
from prefmoe.checkpoint import checkpoint_exists, load_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.locate import load_dataset
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.experiments.run_kind import run_for
from prefmoe.prefs.criteria import energy_criterion
from prefmoe.rl.algorithm import make_algorithm
from prefmoe.rl.config import IQLConfig
from prefmoe.rl.evaluate import evaluate_in_env
from prefmoe.rl.iql import IQL, advantage_weights
from prefmoe.rl.policy_run import CHECKPOINT, RESULT, load_policy, read_run_config
from prefmoe.rl.replay import TransitionBuffer, observation_stats
from prefmoe.training.metrics import spearman

PHASES = ("approach", "success", "random", "noisy fail")
SOURCES = ("scripted action", "random action, scripted episode", "random episode")
SCRIPTED_PHASES = ("approach", "success", "noisy fail")
"""The phases of scripted episodes, whose steps hold the scripted policy's action or a random one."""


def phase_masks(data: OfflineDataset, skip: int) -> dict[str, np.ndarray]:
    """(N,) boolean mask of each phase's steps; an episode's first `skip` steps belong to none."""
    for key in ("success", "epsilon"):
        if key not in data.infos:
            raise SystemExit(f"{data.source}: no 'infos/{key}' (not a MetaWorld dataset of the project's recipe)")
    success = data.infos["success"] > 0.5
    epsilon = data.infos["epsilon"]
    masks = {name: np.zeros(len(data), dtype=bool) for name in PHASES}
    for start, length in zip(data.episode_starts, data.episode_lengths, strict=True):
        steps = np.arange(start + min(skip, length), start + length)
        hit = success[start : start + length]
        if hit.any():
            first = start + int(hit.argmax())
            masks["approach"][steps[steps < first]] = True
            masks["success"][steps[steps >= first]] = True
        elif epsilon[start] >= 1.0:
            masks["random"][steps] = True
        else:
            masks["noisy fail"][steps] = True
    return masks


def reward_to_go(rewards: np.ndarray, data: OfflineDataset, gamma: float) -> np.ndarray:
    """(N,) sum over k >= 0 of gamma**k r[t + k], up to the end of t's episode."""
    out = np.empty(len(rewards), dtype=np.float64)
    for start, length in zip(data.episode_starts, data.episode_lengths, strict=True):
        acc = 0.0
        for t in range(start + length - 1, start - 1, -1):
            acc = float(rewards[t]) + gamma * acc
            out[t] = acc
    return out


def zscored(values: np.ndarray, masks: dict[str, np.ndarray]) -> np.ndarray:
    """`values` z-scored against the steps of every phase together."""
    kept = np.any(np.stack(list(masks.values())), axis=0)
    mu, sd = float(values[kept].mean()), float(values[kept].std())
    if sd == 0.0:
        raise SystemExit("the values are constant over the kept steps; no phase can be told from another")
    return (values - mu) / sd


def phase_means(z: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, float]:
    """Each phase's mean of `z` (values z-scored by `zscored`), nan for an empty phase."""
    return {name: float(z[m].mean()) if m.any() else float("nan") for name, m in masks.items()}


def source_means(z: np.ndarray, masks: dict[str, np.ndarray],
                 sources: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
    """Per phase of the scripted episodes (SCRIPTED_PHASES), the mean of `z` (values z-scored by `zscored`) over
    its steps with the scripted policy's action and over those with a random one (nan where there are none)."""
    scripted, random_action = sources[SOURCES[0]], sources[SOURCES[1]]
    return {p: tuple(float(z[masks[p] & s].mean()) if (masks[p] & s).any() else float("nan")  # type: ignore[misc]
                     for s in (scripted, random_action)) for p in SCRIPTED_PHASES}


class StepRecorder(gym.Wrapper):
    """Keeps each episode's first observation and every step's observation, action and info."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episodes: list[dict[str, Any]] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.episodes.append({"start": obs, "obs": [], "actions": [], "infos": []})
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        episode = self.episodes[-1]
        episode["obs"].append(obs)
        episode["actions"].append(np.asarray(action))
        episode["infos"].append(info)
        return obs, reward, terminated, truncated, info


def rollout_rows(policy: Any, task_name: str, episodes: int, seed: int) -> list[str]:
    """One table row per episode of `policy` (anything with SB3's `predict`) on a MetaWorld task."""
    task = get_task(task_name)
    env = StepRecorder(make_env(task, seed=seed))
    try:
        result = evaluate_in_env(policy, env, episodes, seed=seed, max_steps=task.horizon)
    finally:
        env.close()
    rows = []
    for ep, (success, record) in enumerate(zip(result.successes, env.episodes, strict=True)):
        dist = [float(info.get("obj_to_target", np.nan)) for info in record["infos"]]
        size = float(np.abs(np.stack(record["actions"][-100:])).mean())
        rows.append(f"| {ep} | {'yes' if success else 'no'} | {np.round(record['start'][:3], 2).tolist()} | "
                    f"{np.round(record['obs'][-1][:3], 2).tolist()} | {dist[0]:.3f} -> {dist[-1]:.3f} | {size:.3f} |")
    return rows


def action_sources(data: OfflineDataset) -> dict[str, np.ndarray]:
    """(N,) boolean mask of each SOURCES entry: where a step's action came from (`infos/random_action`)."""
    if "random_action" not in data.infos:
        raise SystemExit(f"{data.source}: no 'infos/random_action' (not a MetaWorld dataset of the project's recipe)")
    random_action = data.infos["random_action"] > 0.5
    scripted = data.infos["epsilon"] < 1.0
    return dict(zip(SOURCES, (scripted & ~random_action, scripted & random_action, ~scripted), strict=True))


def policy_dir(path: Path) -> Path:
    """The policy run `path` names (a pipeline cell folder's `policy/`, or a `prefmoe policy train --out` folder),
    found as the CLI finds it (`experiments.run_kind.run_for`); any other folder exits with its one-line reason."""
    try:
        return run_for(path, "policy")
    except PrefMoEError as err:
        raise SystemExit(str(err)) from None


def critic_values(path: Path) -> tuple[OfflineDataset, dict[str, np.ndarray]]:
    """The dataset an IQL run trained on and, per transition, the run's `v`, advantage `adv` and weight `w`.
    `path`: a cell or a policy run folder (policy_dir)."""
    run_dir = policy_dir(path)
    checkpoint = run_dir / CHECKPOINT
    if not checkpoint_exists(checkpoint):
        raise SystemExit(f"{path}: no IQL checkpoint {checkpoint} (only a run trained on this machine keeps one)")
    run = read_run_config(run_dir)
    config = IQLConfig.from_dict(run["config"])
    if config.algo != "iql":
        raise SystemExit(f"{path}: a {config.algo} run, which has no critics")
    data = load_dataset(run["dataset"])  # the file the run trained on (a relabel, or the source for `oracle`)
    if data.fingerprint() != run["dataset_fingerprint"]:
        raise SystemExit(f"{run['dataset']}: not the data {run_dir} trained on (its fingerprint differs)")
    algo = make_algorithm(config, data.obs_dim, data.act_dim, torch.Generator(), torch.device("cpu"))
    assert isinstance(algo, IQL)
    state, _ = load_checkpoint(checkpoint)
    algo.load_state_dict(state["algo"])
    mean, std = observation_stats(data, config.normalize_states)  # the normalization the run trained with
    batch = TransitionBuffer.from_dataset(data, data.rewards, mean, std).all_rows()
    with torch.no_grad():
        adv = algo.nets.advantages(batch)
        w = advantage_weights(adv, float(config.beta), config.max_weight)  # type: ignore[arg-type]
        v = algo.value(batch.obs)
    return data, {"v": v.numpy(), "adv": adv.numpy(), "w": w.numpy(), "clipped": (w >= config.max_weight).numpy()}


def final_score(path: Path) -> float | None:
    """The final evaluation score of the IQL run in `path` (a cell or a policy run folder), None if unfinished."""
    result = policy_dir(path) / RESULT
    return float(read_json(result)["score"]) if result.exists() else None


def _share_rows(cell: Path, masks: dict[str, np.ndarray], columns: list[tuple[np.ndarray, str]],
                w: np.ndarray) -> list[str]:
    """A row per mask: the cell, the mask's name, each column's mean over the mask (formatted by its spec), the
    mask's share of the steps and its share of the summed weight `w` ("-" and 0 for an empty mask)."""
    total = float(w.sum())
    rows = []
    for name, m in masks.items():
        cells = [format(float(x[m].mean()), spec) for x, spec in columns] if m.any() else ["-"] * len(columns)
        shares = f"{m.mean():.3f} | {w[m].sum() / total:.3f}" if m.any() else "0 | 0"
        rows.append(f"| {cell.name} | {name} | " + " | ".join(cells) + f" | {shares} |")
    return rows


def critic_rows(cell: Path, skip: int) -> tuple[list[str], list[str], float]:
    """(a row per phase, a row per action source, the scripted actions' share of the weight) of the cell's critics,
    each row beginning with the cell's name."""
    data, values = critic_values(cell)
    v, adv, w, clipped = values["v"], values["adv"], values["w"], values["clipped"]
    by_source = action_sources(data)
    phases = _share_rows(cell, phase_masks(data, skip), [(v, ".1f"), (adv, "+.3f"), (w, ".2f")], w)
    sources = _share_rows(cell, by_source, [(adv, "+.3f"), (w, ".2f"), (clipped, ".3f")], w)
    return phases, sources, float(w[by_source[SOURCES[0]]].sum() / w.sum())


def _critic_tables(cells: list[Path], skip: int) -> None:
    phases, sources, pairs = [], [], []
    for cell in cells:
        p, s, share = critic_rows(cell, skip)
        phases += p
        sources += s
        score = final_score(cell)
        if score is not None:
            pairs.append((share, score))
    print("\nIQL critics per phase (V and A in the run's scaled reward units)")
    print("| cell | phase | V mean | A mean | weight mean | share of steps | share of weight |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(phases))
    print("\nIQL advantage weights by the action's source (behaviour cloning: weight share = step share)")
    print("| cell | source | A mean | weight mean | weights at the clip | share of steps | share of weight |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(sources))
    if len(pairs) >= 3:
        share, score = np.array(pairs).T
        rho = spearman(share, score)
        print(f"\nSpearman of the scripted actions' weight share with the final score over the {len(pairs)} finished "
              "runs: " + ("undefined (one side constant)" if rho is None else f"{rho:+.2f}"))


def _phase_tables(paths: list[Path], skip: int, gamma: float) -> None:
    rows: dict[str, list[str]] = {"per-step reward": [], f"discounted reward to go (gamma {gamma:g})": []}
    by_source: list[str] = []
    fingerprint = None
    for i, path in enumerate(paths):
        data = load_dataset(path)
        relabel = data.metadata.get("relabel", {})
        if i == 0:
            fingerprint = relabel.get("dataset_fingerprint")
        elif relabel.get("dataset_fingerprint") != fingerprint:
            raise SystemExit(f"{path}: not a relabel of the dataset {paths[0]} relabels (its fingerprint differs)")
        if i == 0:  # every file relabels the same dataset (checked above), so the phases are the first file's
            first, masks, sources = data, phase_masks(data, skip), action_sources(data)
        series = [("true reward", "-", data.infos["true_reward"])] if i == 0 and "true_reward" in data.infos else []
        label = path.parent.name if path.name == "relabeled.hdf5" else path.stem  # a cell's file: the cell's name
        series.append((label, relabel.get("readout", "markovian"), data.rewards))
        for name, readout, rewards in series:
            values = np.asarray(rewards, np.float64)
            z = zscored(values, masks)
            for table, v in zip(rows, (z, zscored(reward_to_go(values, data, gamma), masks)), strict=True):
                means = phase_means(v, masks)
                rows[table].append(f"| {name} | {readout} | " + " | ".join(f"{means[p]:+.2f}" for p in PHASES) + " |")
            pairs = source_means(z, masks, sources)
            by_source.append(f"| {name} | {readout} | "
                             + " | ".join(f"{pairs[p][0]:+.2f} / {pairs[p][1]:+.2f}" for p in SCRIPTED_PHASES) + " |")
    for table, lines in rows.items():
        print(f"\n{table}, phase means z-scored over the kept steps")
        print("| file | readout | " + " | ".join(PHASES) + " |")
        print("|---" * (len(PHASES) + 2) + "|")
        print("\n".join(lines))
    print(f"(steps per phase: {', '.join(f'{p} {int(m.sum())}' for p, m in masks.items())})")
    print("\nper-step reward of the scripted policy's actions / of random actions, within each phase of the scripted "
          "episodes (z-scored as above)")
    print("| file | readout | " + " | ".join(SCRIPTED_PHASES) + " |")
    print("|---" * (len(SCRIPTED_PHASES) + 2) + "|")
    print("\n".join(by_source))
    print(action_size_line(first, sources))


def action_size_line(data: OfflineDataset, sources: dict[str, np.ndarray]) -> str:
    """Mean squared action norm per source, and the true reward's correlation with low energy (minus that norm):
    where the scripted actions are the larger ones and the task pays effort, a crowd that prefers low energy ranks
    the expert's steps below random play."""
    low_energy = energy_criterion(data.actions)
    sizes = ", ".join(f"{name} {-low_energy[m].mean():.2f}" for name, m in sources.items() if m.any())
    line = f"(squared action norm: {sizes}"
    true = data.infos.get("true_reward", None if "relabel" in data.metadata else data.rewards)  # a source: its own
    if true is not None:
        line += f"; correlation of the true reward with low energy {np.corrcoef(true, low_energy)[0, 1]:+.2f}"
    return line + ")"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help="relabeled HDF5 files of one MetaWorld dataset")
    parser.add_argument("--skip", type=int, default=10, help="steps left out at each episode start")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount of the reward to go (IQL's)")
    parser.add_argument("--rollout", action="append", default=[], type=Path, metavar="CELL",
                        help="a pipeline cell folder whose policy to roll out")
    parser.add_argument("--critics", action="extend", nargs="+", default=[], type=Path, metavar="CELL",
                        help="pipeline cell folders or policy run folders whose IQL critics to read (their last "
                        "checkpoints)")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=777, help="first reset seed of the rollouts")
    args = parser.parse_args()
    if not args.files and not args.rollout and not args.critics:
        parser.error("give relabeled files, --rollout CELL or --critics CELL")
    torch.set_num_threads(1)
    if args.files:
        _phase_tables(args.files, args.skip, args.gamma)
    if args.critics:
        _critic_tables(args.critics, args.skip)
    for cell in args.rollout:
        run_dir = policy_dir(cell)
        actor, _ = load_policy(run_dir)
        actor.eval()
        print(f"\n{cell.name}: {args.episodes} episodes of the final policy")
        print("| episode | success | hand at start | hand at end | obj_to_target first -> last | mean abs action, "
              "last 100 steps |")
        print("|---|---|---|---|---|---|")
        print("\n".join(rollout_rows(actor, read_run_config(run_dir)["task"], args.episodes, args.seed)))


if __name__ == "__main__":
    main()
