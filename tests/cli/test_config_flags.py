"""Every config field a command exposes has a flag, and the flag's help is the field's docstring."""

from __future__ import annotations

import argparse

import pytest

from prefmoe.cli.config_flags import FLAGS_KEY, add_config_flags, flag_values
from prefmoe.cli.main import build_parser, main
from prefmoe.config_base import ConfigDict, field_docs, field_types

# (command, config, fields without a flag and why)
EXPOSED = [
    (("run",), "prefmoe.experiments.pipeline:PipelineConfig", {"task": "the positional TASK"}),
    (("reward", "train"), "prefmoe.models.config:ModelConfig", {"annotators": "set from the pool by the run"}),
    (("reward", "train"), "prefmoe.training.config:TrainConfig", {}),
    (("reward", "train"), "prefmoe.training.rime:RimeConfig", {}),
    (("policy", "train"), "prefmoe.rl.config:IQLConfig", {}),
    (("labels", "simulate"), "prefmoe.prefs.crowd:CrowdConfig", {}),
    (("data", "build"), "prefmoe.data.build_metaworld:MetaWorldBuildConfig", {}),
    (("data", "build"), "prefmoe.data.sac_snapshots:SACTrainConfig", {}),
    (("data", "build"), "prefmoe.data.build_locomotion:LocomotionBuildConfig", {"train": "SACTrainConfig's flags"}),
    (("data", "build"), "prefmoe.data.build_antmaze:AntMazeBuildConfig",
     {"controller": "the controller's task is part of the recipe, not a size option",
      "train": "--controller-steps and --hidden"}),
]


def _config(path: str) -> type[ConfigDict]:
    module, name = path.split(":")
    return getattr(__import__(module, fromlist=[name]), name)


def _leaf(command: tuple[str, ...]) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = build_parser(command[0])
    for name in command:
        subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = subparsers.choices[name]
    parser.format_help()  # a lazily built command adds its flags here
    return parser


@pytest.mark.parametrize(("command", "config", "without"), EXPOSED, ids=[f"{' '.join(c)}-{p.split(':')[1]}"
                                                                          for c, p, _ in EXPOSED])
def test_every_config_field_has_a_flag_whose_help_is_its_docstring(command, config, without) -> None:
    cls = _config(config)
    parser = _leaf(command)
    flags = parser.get_default(FLAGS_KEY)
    docs = field_docs(cls)
    for name in field_types(cls):
        if name in without:
            assert f"{cls.__name__}.{name}" not in flags
            continue
        assert f"{cls.__name__}.{name}" in flags, f"{cls.__name__}.{name} has no flag in `prefmoe {' '.join(command)}`"
        flag = flags[f"{cls.__name__}.{name}"].flag
        text = parser._option_string_actions[flag].help.replace("%%", "%")
        assert docs.get(name), f"{cls.__name__}.{name} has no docstring, so {flag} has no help"
        assert text == docs[name] or text.startswith(docs[name] + " (default "), (flag, text)


def test_field_docs_reads_each_fields_docstring_whole_and_skips_fields_without_one() -> None:
    from tests.cli.flag_fixture import Toy

    docs = field_docs(Toy)
    assert docs == {"steps": "Gradient updates, one per batch.", "rate": "Learning rate."}
    assert field_types(Toy) == {"steps": (int, False), "rate": (float, True), "name": (str, False),
                                "sizes": (tuple, False), "on": (bool, False)}


def test_generated_flags_override_only_what_was_given_and_parse_their_types() -> None:
    from tests.cli.flag_fixture import Toy

    parser = argparse.ArgumentParser()
    add_config_flags(parser, Toy, rename={"sizes": "hidden"})
    args = parser.parse_args(["--steps", "3", "--hidden", "8,4", "--no-on"])
    assert flag_values(args, Toy) == {"steps": 3, "sizes": (8, 4), "on": False}
    assert Toy().replace(**flag_values(args, Toy)) == Toy(steps=3, sizes=(8, 4), on=False)
    assert flag_values(parser.parse_args([]), Toy) == {}


def test_an_invalid_value_names_the_flag_that_set_it(tmp_path, capsys) -> None:
    assert main(["policy", "train", "--dataset", str(tmp_path / "none.hdf5"), "--out", str(tmp_path / "r"),
                 "--final-episodes", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--final-episodes must be at least 0" in err and err.count("\n") == 1


def test_run_lists_every_registered_model_and_the_reference_methods() -> None:
    from prefmoe.experiments.pipeline import REFERENCE_METHODS, PipelineConfig
    from prefmoe.models.registry import model_names

    assert PipelineConfig.field_choices()["model"] == [*model_names(), *REFERENCE_METHODS]
    help_text = _leaf(("reward", "train"))._option_string_actions["--model"].help
    assert all(name in help_text.replace("-\n", "-") for name in model_names())
