"""Synthetic sweep folders for report tests: records of the shape `run_sweep` writes, no runs needed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefmoe.atomic import write_json


def _record(task: str, model: str, seed: int, score: float | None, extra: dict[str, Any] | None = None,
            reward: dict[str, Any] | None = None) -> dict[str, Any]:
    config = {"task": task, "model": model, "seed": seed, "preset": "cpu", "flip_rate": 0.0, "experts": None,
              "stage": "all" if score is not None else "reward", "threads": 1, "dataset": None, **(extra or {})}
    suffix = "-".join(f"{k}{v}" for k, v in sorted((extra or {}).items()))
    result: dict[str, Any] = {"config": config}
    if model not in ("oracle", "bc"):
        result["reward"] = reward or {"val_accuracy": 0.7, "gt_accuracy": 0.8, "bayes_ceiling": 0.75,
                                      "return_spearman": 0.5, "routing": None}
    if score is not None:
        result["eval"] = {"metric": "success_rate", "score": score}
    return {"cell_id": f"{task}--{model}--s{seed}--{suffix}", "status": "done", "config": config, "result": result,
            "timings": {"wall_s": 1.0}}


def write_table_sweep(root: Path) -> Path:
    """hopper-medium-replay and button-press x {mr, prefmoe, oracle} x 3 seeds; PrefMoE scores highest; one
    AntMaze cell missing."""
    base = {"mr": 40.0, "prefmoe": 50.0, "oracle": 70.0}
    for task in ("hopper-medium-replay", "button-press"):
        for model, score in base.items():
            for seed in range(3):
                routing = ({"utilization": [0.3, 0.7], "ami_type": 0.2} if model == "prefmoe" else None)
                rec = _record(task, model, seed, score + seed, reward={"val_accuracy": 0.7, "gt_accuracy": 0.8,
                                                                       "bayes_ceiling": 0.75, "return_spearman": 0.5,
                                                                       "routing": routing})
                write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    missing = _record("antmaze-medium-play", "mr", 0, None, {"stage": "all"})
    write_json(root / "missing" / "antmaze.json", {"cell_id": missing["cell_id"], "status": "missing",
                                                  "config": missing["config"], "reason": "no AntMaze builder yet"})
    write_json(root / "spec.json", {"name": "mini-table", "description": "test sweep"})
    return root


def write_noise_sweep(root: Path) -> Path:
    """hopper-medium-replay x {mr, prefmoe} x flip 0, 0.2 x 2 seeds; scores fall with the flip rate."""
    for model, top in (("mr", 40.0), ("prefmoe", 60.0)):
        for flip in (0.0, 0.2):
            for seed in range(2):
                rec = _record("hopper-medium-replay", model, seed, top * (1 - flip) + seed, {"flip_rate": flip})
                write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    write_json(root / "spec.json", {"name": "mini-noise", "vary": "flip_rate"})
    return root


def _scored_records(task: str, methods: dict[str, list[float]], half: float):
    """(record, score) per method and seed (the seed is the position in its list): a final evaluation over 50
    episodes with the interval score +- half."""
    for model, values in methods.items():
        for seed, score in enumerate(values):
            rec = _record(task, model, seed, score)
            rec["result"]["eval"].update({"ci95": [score - half, score + half], "episodes": 50})
            yield rec, score


def write_scores_sweep(root: Path, methods: dict[str, list[float]], task: str = "hopper-medium-replay") -> Path:
    """One task's final scores per method and seed (intervals of +- 2), nothing else."""
    for rec, _ in _scored_records(task, methods, half=2.0):
        write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    write_json(root / "spec.json", {"name": "mini-headroom"})
    return root


def write_headroom_sweep(root: Path) -> Path:
    """oracle / zero / bc on three tasks: button-press with headroom (3 seeds), door-open without any (1 seed),
    hopper-medium-replay near the threshold (1 seed); walker2d missing its dataset."""
    scores = {"button-press": {"oracle": [90.0, 94.0, 98.0], "zero": [50.0, 52.0, 54.0], "bc": [60.0, 54.0, 48.0]},
              "door-open": {"oracle": [80.0], "zero": [82.0], "bc": [70.0]},
              "hopper-medium-replay": {"oracle": [30.0], "zero": [22.0], "bc": [18.0]}}
    for task, methods in scores.items():
        for rec, score in _scored_records(task, methods, half=5.0):
            rec["result"]["eval"]["evaluations"] = [{"step": 10, "score": score / 2, "episodes": 10},
                                                    {"step": 20, "score": score, "episodes": 10}]
            rec["result"]["dataset"] = ({"normalized_score_mean": 13.0} if task.startswith("hopper")
                                        else {"success_rate": 0.43})
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    for model in ("oracle", "zero", "bc"):
        missing = _record("walker2d-medium-replay", model, 0, None, {"stage": "all"})
        write_json(root / "missing" / f"walker-{model}.json", {
            "cell_id": missing["cell_id"], "status": "missing", "config": missing["config"],
            "reason": "walker2d-medium-replay: no dataset found"})
    write_json(root / "spec.json", {"name": "mini-headroom"})
    return root


def write_readout_sweep(root: Path) -> Path:
    """button-press: prefmoe relabeled `last` and `window` from the same reward models over 3 seeds (window
    higher by 30 + seed), and MR."""
    for seed in range(3):
        for readout, score, step in (("last", 40.0, 0.2), ("window", 70.0 + seed, 0.8)):
            rec = _record("button-press", "prefmoe", seed, score, {"readout": readout})
            rec["result"]["eval"].update({"ci95": [score - 9, score + 9], "episodes": 50})
            rec["result"]["relabel"] = {"spearman_step": step, "spearman_segment": 0.9, "spearman_return": 0.85}
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
        rec = _record("button-press", "mr", seed, 90.0, {"readout": "last"})
        rec["result"]["relabel"] = {"spearman_step": 0.85, "spearman_segment": 0.95, "spearman_return": 0.9}
        write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    write_json(root / "spec.json", {"name": "mini-readout", "vary": "readout"})
    return root


def routing_block(mi: float, ami: float, p95: float) -> dict[str, Any]:
    """A router-diagnostics routing block (`training.router_diagnostics`) of a K = 2 model with routing MI `mi` and
    AMI `ami` with the type and `ami / 2` with the annotator, both nulls' 95th percentile at `p95`."""
    return {"mutual_information": mi, "ami_type": ami, "ami_type_null": {"null_mean": 0.0, "null_p95": p95},
            "ami_annotator": ami / 2, "ami_annotator_null": {"null_mean": 0.0, "null_p95": p95},
            "context_spread": 0.7, "gate_entropy": 1.3, "mean_gate_entropy": 1.3 + mi, "expert_correlation": 0.99,
            "expert_spread": 0.01, "gradient_norms": {"router": 0.001, "experts": 0.1, "router_to_experts": 0.01},
            "experts": 2, "utilization": [0.4, 0.6], "load_by_type": {"0": [0.3, 0.7], "1": [0.5, 0.5]}}


def write_router_sweep(root: Path) -> Path:
    """Two crowds x {prefmmt, prefmoe, prefmoe-router-sharp} x 3 seeds: the sharp variant routes on the switch
    crowd in every seed, on the random crowd in seeds 0 and 1 only (seed 2's AMI is below its null)."""
    for crowd, assignment in (("switch", "by-feature"), ("types", "random")):
        for model in ("prefmmt", "prefmoe", "prefmoe-router-sharp"):
            for seed in range(3):
                routing = None
                if model == "prefmoe":
                    routing = routing_block(0.002, 0.0, 0.01)
                elif model == "prefmoe-router-sharp":
                    weak = crowd == "types" and seed == 2
                    routing = routing_block(0.3, 0.005 if weak else 0.4, 0.01)
                reward = {"val_accuracy": 0.8, "gt_accuracy": 0.7, "bayes_ceiling": 0.9, "routing": routing}
                rec = _record("hopper-medium-replay", model, seed, None, {"crowd": crowd, "assignment": assignment},
                              reward=reward)
                write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    write_json(root / "spec.json", {"name": "mini-router"})
    return root


def annotator_reward(val: float, gt: float, annotators: dict[str, Any] | None = None) -> dict[str, Any]:
    """A reward block with validation accuracy `val`, task-reward accuracy `gt` and, given, an annotators block."""
    out = {"val_accuracy": val, "gt_accuracy": gt, "bayes_ceiling": 0.94, "return_spearman": 0.7, "routing": None}
    if annotators is not None:
        out["annotators"] = annotators
    return out


def write_annotator_sweep(root: Path, ami_by_seed: tuple[float, ...] = (0.6, 0.3, 0.55), typed: bool = False) -> Path:
    """hopper-medium-replay x crowd 10, 100 x {prefmmt, pt, prefmoe-annotator} x 3 seeds; the annotator-aware
    model's AMI with the type per seed `ami_by_seed` (null p95 0.4). `typed`: its blocks also name each annotator's
    type and argmax expert, the population weights and the groups of types, as a simulated crowd's do."""
    for seed in range(3):
        for n in (10, 100):
            for model, val in (("prefmmt", 0.62), ("pt", 0.60)):
                rec = _record("hopper-medium-replay", model, seed, None, {"annotators": n},
                              reward=annotator_reward(val, 0.76))
                write_json(root / "results" / f"{rec['cell_id']}.json", rec)
            block: dict[str, Any] = {
                "population_accuracy": 0.63, "confident_share": 0.1 * (seed + 1), "ami_type": ami_by_seed[seed],
                "ami_type_null": {"null_p95": 0.4, "null_mean": 0.0, "p_value": 0.01}, "ami_type_ceiling": 0.52,
                "rewards": {"population": {"gt_accuracy": 0.95}, "expert-0": {"gt_accuracy": 0.4 + 0.1 * seed}}}
            if typed:
                block["rewards"]["expert-1"] = {"gt_accuracy": 0.6}
                block.update(annotators=[{"id": i, "type": i % 3, "expert": i % 2} for i in range(6)],
                             population=[0.6, 0.4], type_groups=[0, 0, 1])
            rec = _record("hopper-medium-replay", "prefmoe-annotator", seed, None, {"annotators": n},
                          reward=annotator_reward(0.83, 0.95, block))
            write_json(root / "results" / f"{rec['cell_id']}.json", rec)
    write_json(root / "spec.json", {"name": "mini-annotator"})
    return root
