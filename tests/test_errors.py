from __future__ import annotations

from prefmoe.errors import did_you_mean, unknown_name


def test_unknown_name_suggests_the_closest_choice_and_lists_them_all() -> None:
    message = str(unknown_name("reward model", "prefmo", ["mr", "pt", "prefmoe"]))
    assert message == "unknown reward model 'prefmo'; did you mean 'prefmoe'? (choose from mr, pt, prefmoe)"


def test_unknown_name_without_a_close_choice_gives_no_suggestion() -> None:
    assert "did you mean" not in str(unknown_name("preset", "zzz", ["smoke", "cpu", "paper"]))


def test_unknown_name_takes_a_listing_instead_of_the_choices() -> None:
    message = str(unknown_name("task", "hoper", ["hopper"], listing="`prefmoe tasks` lists them"))
    assert message.endswith("(`prefmoe tasks` lists them)") and "hopper" in message


def test_did_you_mean_is_empty_when_nothing_is_close() -> None:
    assert did_you_mean("qqq", ["smoke", "cpu"]) == ""
