"""One way to print a number on the command line: `-` for a missing or non-finite value, 3 decimals by default."""

from __future__ import annotations

import math

from prefmoe.cli.reward import format_metrics
from prefmoe.cli.run import format_summary
from prefmoe.display import MISSING, number, percent


def test_a_missing_or_non_finite_value_prints_one_marker_and_numbers_their_digits() -> None:
    assert [number(v) for v in (None, math.nan, math.inf, -math.inf)] == [MISSING] * 4 == ["-"] * 4
    assert number(0.123456) == "0.123" and number(0.123456, 1) == "0.1" and number(12345.678, 1) == "12,345.7"
    assert number(1234567) == "1,234,567" and number(True) == "True" and number("hopper") == "hopper"
    assert percent(0.8532) == "85.3%" and percent(None) == MISSING and percent(math.nan) == MISSING


def test_the_reward_eval_and_the_run_summary_print_a_missing_score_and_a_correlation_alike() -> None:
    metrics = {"run": "r", "model": "mr", "pool": "p", "split": "val", "n_labels": 10, "n_non_tie": 9,
               "val_loss": 0.61234, "val_accuracy": 0.71234, "bayes_ceiling": None, "gt_accuracy": None, "n_gt": 0,
               "return_spearman": 0.51234, "n_segments": 20}
    summary = {"config": {"task": "t", "model": "mr", "preset": "cpu", "seed": 0},
               "dataset": {"n_transitions": 10, "n_episodes": 1},
               "reward": {"val_accuracy": 0.71234, "bayes_ceiling": None, "gt_accuracy": None,
                          "return_spearman": 0.51234},
               "relabel": {"spearman_step": math.nan, "spearman_return": 0.51234}}
    eval_text, run_text = format_metrics(metrics), format_summary(summary, "out")
    assert "gt accuracy - (n=0)" in eval_text and "Bayes ceiling -" in eval_text  # was `n/a` here, `-` in the run's
    assert "return Spearman 0.512" in eval_text and "return Spearman 0.512" in run_text  # was 0.5123 here, 0.512 there
    assert "task-reward accuracy -" in run_text and "per step -, per episode return 0.512" in run_text
