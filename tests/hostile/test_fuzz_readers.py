"""The reader fuzzer (benchmarks/fuzz_readers.py) over every reader of a user's file, at a small fixed budget: no
mutated file crashes a reader, and each reader both accepts and refuses some (so the mutations reach it, and it does
not refuse everything)."""

from __future__ import annotations

from types import ModuleType

import pytest
import torch

from tests.conftest import load_benchmark

ROUNDS = 12
"""Rounds per reader of the default test (with seed 0 every reader has accepted and refused a file by round 4)."""


@pytest.fixture(scope="module")
def fuzzer() -> ModuleType:
    return load_benchmark("fuzz_readers")


def _fuzz(fuzzer: ModuleType, rounds: int, seed: int) -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the script runs; the suite's own setting comes back after
    try:
        tallies = fuzzer.fuzz(list(fuzzer.READERS), rounds, seed=seed, log=lambda _line: None)
    finally:
        torch.set_num_threads(threads)
    assert [line for tally in tallies.values() for line in tally.crashes] == []
    assert {name: tally.iterations for name, tally in tallies.items()} == dict.fromkeys(fuzzer.READERS, rounds)
    return tallies


def test_no_mutated_file_crashes_a_reader_and_each_reader_accepts_some_and_refuses_some(fuzzer) -> None:
    tallies = _fuzz(fuzzer, ROUNDS, seed=0)
    assert {name: (t.accepted > 0, t.refused > 0) for name, t in tallies.items()} == dict.fromkeys(
        fuzzer.READERS, (True, True))


@pytest.mark.slow
def test_no_mutated_file_crashes_a_reader_in_300_rounds_each(fuzzer) -> None:
    _fuzz(fuzzer, 300, seed=1)


def test_a_round_replays_on_its_own_from_first(fuzzer) -> None:
    whole = fuzzer.fuzz(["csv"], 8, seed=0, log=lambda _line: None)["csv"]
    alone = [fuzzer.fuzz(["csv"], 1, seed=0, log=lambda _line: None, first=i)["csv"] for i in range(8)]
    assert (whole.accepted, whole.refused) == (sum(t.accepted for t in alone), sum(t.refused for t in alone))
    assert 0 < whole.accepted < 8  # rounds differ, so replaying round 0 eight times would not add up


def test_the_hdf5_round_that_hung_libhdf5_is_refused(fuzzer) -> None:
    # round 2562 of seed 0 repeats a span over a global heap collection, leaving a free-space object of size 0;
    # libhdf5 looped on it until prefmoe.data.hdf5_heap (the child's time limit would count that as a crash)
    tally = fuzzer.fuzz(["hdf5"], 1, seed=0, log=lambda _line: None, first=2562)["hdf5"]
    assert (tally.refused, tally.crashes) == (1, [])
