from __future__ import annotations

import pytest

from prefmoe.cli.main import main


def _usage_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_an_unknown_flag_prints_the_subcommands_usage_and_the_closest_flag(capsys) -> None:
    err = _usage_error(capsys, ["reward", "train", "--dataset", "d", "--labels", "p", "--model", "mr", "--out", "o",
                                "--epocs", "3"])
    assert err.startswith("usage: prefmoe reward train")
    assert "unrecognized arguments: --epocs" in err and "did you mean '--epochs'?" in err


def test_an_unknown_flag_is_reported_before_missing_required_ones(capsys) -> None:
    err = _usage_error(capsys, ["reward", "train", "--epocs", "3"])
    assert "did you mean '--epochs'?" in err and "required" not in err


def test_an_unknown_flag_with_a_value_after_equals_still_gets_a_suggestion(capsys) -> None:
    err = _usage_error(capsys, ["run", "--modle=mr"])
    assert err.startswith("usage: prefmoe run") and "did you mean '--model'?" in err


def test_an_abbreviated_flag_is_still_accepted(capsys) -> None:
    err = _usage_error(capsys, ["reward", "train", "--epoch", "3"])  # --epochs, abbreviated: only required missing
    assert "unrecognized" not in err and "required" in err


def test_an_invalid_choice_names_the_closest_one(capsys) -> None:
    err = _usage_error(capsys, ["policy", "train", "--dataset", "d", "--out", "o", "--preset", "cpuu"])
    assert err.startswith("usage: prefmoe policy train") and "did you mean 'cpu'?" in err


def test_a_misspelt_command_names_the_closest_command(capsys) -> None:
    assert "did you mean 'policy'?" in _usage_error(capsys, ["polcy", "train"])
