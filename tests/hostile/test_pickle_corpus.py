"""Hostile pickles against the Uni-RLHF label reader, all loaded in one subprocess so a crash fails a test."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import prefmoe
from tests.hostile.pickles import hostile_corpus

CASES = sorted(hostile_corpus("MARKER"))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("hostile_pickles")
    marker = root / "code_ran"
    folder = root / "cases"
    folder.mkdir()
    for name, raw in hostile_corpus(str(marker)).items():
        (folder / f"{name}.pkl").write_bytes(raw)
    env = {**os.environ, "PYTHONPATH": str(Path(prefmoe.__file__).resolve().parents[1])}
    proc = subprocess.run([sys.executable, str(Path(__file__).with_name("pickle_runner.py")), str(folder)],
                          capture_output=True, text=True, env=env, timeout=600, cwd=root)
    events = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    started = [e["case"] for e in events if e["event"] == "start"]
    ended = {e["case"]: e for e in events if e["event"] == "end"}
    return {"returncode": proc.returncode, "stderr": proc.stderr, "started": started, "ended": ended,
            "marker": marker, "folder": folder}


def test_the_corpus_loads_to_the_end_without_crashing_the_interpreter(corpus: dict[str, Any]) -> None:
    crashed = [c for c in corpus["started"] if c not in corpus["ended"]]
    assert corpus["returncode"] == 0, f"exit {corpus['returncode']} in case {crashed}: {corpus['stderr'][-2000:]}"
    assert sorted(corpus["ended"]) == CASES


@pytest.mark.parametrize("case", CASES)
def test_hostile_pickle_is_refused_with_one_line_naming_the_file(corpus: dict[str, Any], case: str) -> None:
    result = corpus["ended"].get(case)
    assert result is not None, f"{case} never finished (the interpreter died on it)"
    assert result["outcome"] == "refused", result
    message = result["detail"]
    assert message.startswith(str(corpus["folder"] / f"{case}.pkl") + ":")
    assert "\n" not in message and len(message) < 400


def test_no_payload_runs_code(corpus: dict[str, Any]) -> None:
    assert corpus["ended"], "the corpus did not run"
    assert not corpus["marker"].exists()
