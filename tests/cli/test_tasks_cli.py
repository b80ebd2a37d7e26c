"""`prefmoe tasks`: the table and its JSON."""

from __future__ import annotations

import json

import pytest

from prefmoe.cli.main import main
from prefmoe.envs.tasks import TASKS


def test_tasks_json_is_a_list_of_task_objects(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tasks", "--json"]) == 0
    tasks = json.loads(capsys.readouterr().out)
    assert isinstance(tasks, list) and len(tasks) == len(TASKS)
    for t in tasks:
        assert {"name", "domain", "env_id", "metric"} <= set(t)
    by_name = {t["name"]: t for t in tasks}
    assert by_name["hopper-medium-replay"]["env_id"] == "Hopper-v5"
    assert by_name["button-press"]["metric"] == "success_rate"
    assert by_name["antmaze-large-play"]["domain"] == "antmaze"


def test_tasks_paper_lists_13(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tasks", "--paper", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 13


def test_tasks_table_has_one_row_per_task(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tasks"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:3] == ["task", "domain", "env"]
    assert len(lines) == len(TASKS) + 1
    antmaze = next(line for line in lines if line.startswith("antmaze-medium-play"))
    assert antmaze.split()[-1] == "antmaze"
