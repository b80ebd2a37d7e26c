from __future__ import annotations

import json

from prefmoe.experiments.pipeline import PipelineResult
from prefmoe.rl.policy_run import PolicyResult

POLICY = {"task": "button-press", "metric": "success_rate", "score": 42.0, "ci95": [30.0, 55.0], "episodes": 50,
          "returns": [1.0] * 50, "return_mean": 1.0, "step": 100000, "algo": "iql", "best": None}


def test_a_policy_result_is_the_dict_it_holds_for_code_and_json() -> None:
    result = PolicyResult(POLICY)
    assert result == POLICY and json.loads(json.dumps(result)) == POLICY


def test_a_policy_results_repr_is_its_headline_and_keys_not_every_episode() -> None:
    text = repr(PolicyResult(POLICY))
    assert text.startswith("PolicyResult(iql on button-press after 100000 updates: success_rate 42.0 (95% CI "
                           "30.0-55.0) over 50 episodes")
    assert "keys task, metric, score" in text and "1.0, 1.0" not in text


def test_an_interrupted_runs_result_says_so() -> None:
    assert "interrupted at step 250 of 500" in repr(PolicyResult({"state": "interrupted", "step": 250, "steps": 500}))


def test_a_pipeline_results_repr_names_the_cell_and_its_scores() -> None:
    result = PipelineResult({"config": {"task": "button-press", "model": "prefmoe", "preset": "cpu", "seed": 0},
                             "reward": {"val_accuracy": 0.8123}, "eval": POLICY})
    assert repr(result).startswith("PipelineResult(button-press prefmoe cpu seed 0; reward validation accuracy "
                                   "0.812; policy success_rate 42.0 over 50 episodes; keys config, reward, eval)")


def test_a_result_missing_what_its_headline_needs_still_has_a_repr() -> None:
    assert repr(PolicyResult({"task": "t"})) == "PolicyResult(incomplete; keys task)"


def test_ipython_shows_the_one_line_repr() -> None:
    class Printer:  # the part of IPython's RepresentationPrinter that _repr_pretty_ uses
        def __init__(self) -> None:
            self.out: list[str] = []

        def text(self, s: str) -> None:
            self.out.append(s)

    printer = Printer()
    PolicyResult(POLICY)._repr_pretty_(printer, False)
    assert printer.out == [repr(PolicyResult(POLICY))]
