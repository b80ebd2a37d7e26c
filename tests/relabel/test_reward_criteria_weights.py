"""benchmarks/reward_criteria_weights.py: the least-squares fit, each domain's default criteria, and the error a
file list swallowed by --criteria gets."""

from __future__ import annotations

import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from prefmoe.envs.tasks import ANTMAZE, LOCOMOTION, METAWORLD
from prefmoe.prefs.criteria import CRITERIA
from tests.conftest import load_benchmark


@pytest.fixture(scope="module")
def weights() -> ModuleType:
    return load_benchmark("reward_criteria_weights")


def test_fit_recovers_standardized_coefficients_and_r2(weights: ModuleType) -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5000, 2)) * [1.0, 3.0] + [2.0, -1.0]
    y = 4.0 * x[:, 0] - 0.5 * x[:, 1] + 7.0
    coef, r2 = weights.fit(y, x)
    z = weights.zscore(x)
    expected = np.linalg.lstsq(np.c_[z, np.ones(len(z))], weights.zscore(y), rcond=None)[0][:2]
    assert coef == pytest.approx(expected) and r2 == pytest.approx(1.0)
    _, r2_noisy = weights.fit(y + rng.normal(scale=20.0, size=len(y)), x)
    assert 0.0 < r2_noisy < 0.5


def test_every_domain_has_default_criteria_of_its_own(weights: ModuleType) -> None:
    for domain in (LOCOMOTION, METAWORLD, ANTMAZE):
        default = weights.DEFAULT_CRITERIA[domain]
        assert len(default) >= 2 and set(default) <= set(CRITERIA[domain])
    assert "success" not in weights.DEFAULT_CRITERIA[METAWORLD]  # collinear with the task reward on segments
    assert weights.DEFAULT_CRITERIA[LOCOMOTION][0] == "forward"


def test_files_swallowed_by_criteria_get_a_hint(weights: ModuleType, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sys, "argv", ["reward_criteria_weights.py", "--dataset", "d.hdf5", "--criteria", "task",
                                      "a/relabeled.hdf5"])
    with pytest.raises(SystemExit) as stop:
        weights.main()
    assert stop.value.code == 2 and "before --criteria" in capsys.readouterr().err


@pytest.mark.parametrize("criteria", [["task"], ["task", "energy"]])
def test_one_or_more_criteria_fit_a_relabeled_file(weights: ModuleType, button_press: Path, tmp_path: Path,
                                                   criteria: list[str], monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A single criterion has no ratio column (it once crashed on `criteria[1]`); the true reward scaled by 3 fits
    the task criterion with R^2 1 either way."""
    from prefmoe.data.hdf5 import save_hdf5
    from prefmoe.data.locate import load_dataset

    base = load_dataset(button_press)
    relabeled = base.with_rewards(3.0 * base.rewards,
                                  {"relabel": {"dataset_fingerprint": base.fingerprint(), "readout": "last"}})
    path = save_hdf5(relabeled, tmp_path / "cell" / "relabeled.hdf5")
    monkeypatch.setattr(sys, "argv", ["reward_criteria_weights.py", str(path), "--dataset", str(button_press),
                                      "--criteria", *criteria])
    weights.main()
    out = capsys.readouterr().out.splitlines()
    header = next(line for line in out if line.startswith("| segment sums of"))
    row = next(line for line in out if line.startswith("| cell |"))
    assert ("energy / task" in header) == (len(criteria) == 2)
    assert len(row.split("|")) == len(header.split("|"))
    if len(criteria) == 1:
        assert row.split("|")[3].strip() == "+1.00" and row.split("|")[4].strip() == "1.00"
