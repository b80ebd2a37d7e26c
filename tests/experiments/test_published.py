"""The transcribed Table 1: every paper task and method, and averages that match the rows where the paper's do."""

from __future__ import annotations

import numpy as np

from prefmoe.envs.tasks import get_task, list_tasks
from prefmoe.experiments.published import PUBLISHED_AVERAGES, PUBLISHED_TABLE1, published


def test_published_table_covers_the_13_paper_tasks_and_four_methods():
    assert set(PUBLISHED_TABLE1) == {t.name for t in list_tasks(paper_only=True)}
    assert all(set(row) == {"mr", "rime", "prefmmt", "prefmoe"} for row in PUBLISHED_TABLE1.values())
    assert published("hopper-medium-replay", "prefmoe") == (85.8, 2.1)
    assert published("hopper-medium-replay", "bc") is None


def test_printed_domain_averages_match_the_rows_except_prefmoes_gym_average():
    for domain, by_model in PUBLISHED_AVERAGES.items():
        for model, (mean, _std) in by_model.items():
            rows = [v[model][0] for t, v in PUBLISHED_TABLE1.items() if get_task(t).domain == domain]
            gap = abs(float(np.mean(rows)) - mean)
            if (domain, model) == ("locomotion", "prefmoe"):
                assert round(float(np.mean(rows)), 1) == 83.5 and mean == 84.3  # the paper's own inconsistency
            else:
                assert gap < 0.06, (domain, model)
