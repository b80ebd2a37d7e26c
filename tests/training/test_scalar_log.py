from __future__ import annotations

import sys
import types

import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.training.scalar_log import WandbRun, open_scalar_writer, open_wandb


class FakeWandbRun:
    def __init__(self) -> None:
        self.logged: list[dict] = []
        self.finished = False

    def log(self, data: dict) -> None:
        self.logged.append(dict(data))

    def finish(self) -> None:
        self.finished = True


def fake_wandb_module(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """A `wandb` module whose init records its arguments and returns a FakeWandbRun (as `run`)."""
    inits: list[dict] = []
    module = types.ModuleType("wandb")

    def init(**kwargs: object) -> FakeWandbRun:
        inits.append({**kwargs, "run": FakeWandbRun()})
        return inits[-1]["run"]  # type: ignore[return-value]

    module.init = init  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "wandb", module)
    return inits


def test_no_writer_is_opened_when_nothing_is_asked_for(tmp_path) -> None:
    assert open_scalar_writer(tmp_path) is None


def test_a_wandb_writer_logs_each_steps_scalars_at_once_under_its_prefix_with_the_step() -> None:
    run = FakeWandbRun()
    writer = open_scalar_writer("unused", wandb=WandbRun(run).scoped("policy/"))
    writer.add_scalar("losses/q", 1.5, 10)
    writer.add_scalar("eval/score", 20.0, 10)
    writer.add_scalar("losses/q", 1.0, 20)
    writer.flush()
    assert run.logged == [{"policy/losses/q": 1.5, "policy/eval/score": 20.0, "policy/step": 10},
                          {"policy/losses/q": 1.0, "policy/step": 20}]


def test_scoped_prefixes_nest() -> None:
    assert WandbRun(FakeWandbRun()).scoped("policy/").scoped("seed1/").prefix == "policy/seed1/"


def test_open_wandb_names_the_run_and_keeps_its_files_in_the_folder(tmp_path, monkeypatch) -> None:
    inits = fake_wandb_module(monkeypatch)
    run = open_wandb("proj", "bp-run", {"seed": 0}, tmp_path / "out")
    assert inits[0]["project"] == "proj" and inits[0]["name"] == "bp-run" and inits[0]["config"] == {"seed": 0}
    assert inits[0]["dir"] == str(tmp_path / "out") and (tmp_path / "out").is_dir()
    run.finish()
    assert inits[0]["run"].finished


def test_wandb_missing_is_a_one_line_error(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(PrefMoEError, match=r"--wandb\) needs the wandb package"):
        open_wandb("proj", "name", {}, tmp_path)
