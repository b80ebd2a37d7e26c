"""What a run folder holds, told from its files, and the folder of the kind a command reads.

    kind       what shows it                               written by                  read by
    reward     config.json with a `model_config`           `reward train`              `reward eval`, `relabel`, ...
    policy     config.json with an IQL `config`, a task    `policy train`              `policy eval`
    seeds      seed<N>/ policy runs under one folder       `policy train --seeds`      `policy eval FOLDER/seed<N>`
    pipeline   config.json of a PipelineConfig             `run`                       (its reward/ and policy/)
    sweep      spec.json and results/                      `bench SPEC`                `report`

`run_for(path, "reward")` is the reward-model run that `path` names: the folder itself, or the reward/ run of a
`prefmoe run` folder (the only one it holds, so nothing is chosen for the user); any other folder raises one line
that says what the folder is and which command reads it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from prefmoe.errors import PrefMoEError
from prefmoe.experiments.pipeline import POLICY_DIR, REFERENCE_METHODS, REWARD_DIR
from prefmoe.experiments.sweep import RESULTS
from prefmoe.run_folder import RunFolder

Want = Literal["reward", "policy"]
NAMES: dict[str, str] = {"reward": "a reward-model run", "policy": "a policy run"}
COMMANDS: dict[str, str] = {
    "reward": "`prefmoe reward eval {path} --labels POOL`, `prefmoe relabel {path} ...` or `prefmoe reward inspect "
              "{path} ...`",
    "policy": "`prefmoe policy eval {path}`",
}


@dataclass(frozen=True)
class RunKind:
    """The kind of a folder and what showed it."""

    kind: str
    """`reward`, `policy`, `seeds`, `pipeline`, `sweep`, `missing` or `other`."""
    evidence: str
    """What the folder holds that tells its kind (for the message)."""
    config: dict[str, Any] | None = None
    """Its config.json, where it has one."""


def run_kind(path: str | os.PathLike[str]) -> RunKind:
    """The kind of the folder `path` (see the module docstring)."""
    path = Path(path)
    if not path.is_dir():
        return RunKind("missing", "no such folder" if not path.exists() else "not a folder")
    doc = _config(path)
    if doc is not None:
        if "model_config" in doc:
            return RunKind("reward", "config.json of a reward model", doc)
        if isinstance(doc.get("config"), dict) and "task" in doc:
            return RunKind("policy", "config.json of a policy run", doc)
        if {"task", "model", "preset", "pool_seed"} <= set(doc):
            return RunKind("pipeline", "config.json of `prefmoe run`", doc)
    if (path / "spec.json").is_file() and (path / RESULTS).is_dir():
        return RunKind("sweep", "spec.json and results/")
    seeds = sorted(p.name for p in path.glob("seed*") if p.is_dir() and run_kind(p).kind == "policy")
    if seeds:
        return RunKind("seeds", f"the policy runs {', '.join(seeds)}")
    return RunKind("other", "no config.json" if doc is None else "a config.json of no run this package writes")


def run_for(path: str | os.PathLike[str], want: Want) -> Path:
    """The `want` run folder that `path` names (itself, or a pipeline folder's run of that kind); else one line."""
    path = Path(path)
    found = run_kind(path)
    if found.kind == want:
        return path
    if found.kind == "pipeline":
        return _pipeline_run(path, found.config or {}, want)
    what = NAMES[want]
    if found.kind == "missing":
        raise PrefMoEError(f"{path}: not a run directory ({found.evidence})")
    if found.kind == "other":
        raise PrefMoEError(f"{path}: not {what} ({found.evidence})")
    if found.kind == "seeds":
        first = sorted(p for p in path.glob("seed*") if run_kind(p).kind == "policy")[0]
        raise PrefMoEError(f"{path}: holds {found.evidence} (`policy train --seeds`), not {what}; use "
                           f"{COMMANDS['policy'].format(path=first)} (one seed at a time)")
    if found.kind == "sweep":
        raise PrefMoEError(f"{path}: is a sweep folder ({found.evidence}), not {what}; use `prefmoe report {path}`, "
                           f"or the runs of one cell under {path / 'cells'}")
    raise PrefMoEError(f"{path}: is {NAMES[found.kind]} ({found.evidence}), not {what}; use "
                       f"{COMMANDS[found.kind].format(path=path)}")


def _pipeline_run(path: Path, config: dict[str, Any], want: Want) -> Path:
    sub = path / (REWARD_DIR if want == "reward" else POLICY_DIR)
    if run_kind(sub).kind == want:
        return sub
    model = config.get("model")
    if want == "reward" and model in REFERENCE_METHODS:
        raise PrefMoEError(f"{path}: is a `prefmoe run` folder of the reference method {model!r}, which trains no "
                           f"reward model; use {COMMANDS['policy'].format(path=path / POLICY_DIR)}")
    if want == "policy" and config.get("stage") == "reward":
        raise PrefMoEError(f"{path}: is a `prefmoe run` folder stopped after its reward stage (stage 'reward'), "
                           f"which trains no policy; use {COMMANDS['reward'].format(path=path / REWARD_DIR)}")
    raise PrefMoEError(f"{path}: is a `prefmoe run` folder that has not reached its {want} stage yet ({sub} is "
                       f"missing or unfinished); rerun the same `prefmoe run` command to continue it")


def _config(path: Path) -> dict[str, Any] | None:
    """The folder's config.json, or None where it has none it can read (a missing, garbled or non-object one)."""
    try:
        return RunFolder(path).read_config()
    except PrefMoEError:
        return None
