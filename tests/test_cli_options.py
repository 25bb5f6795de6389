"""The command line mirrors the config dataclasses: every field has an option with the field's default and help."""

from __future__ import annotations

import dataclasses
import math
import typing

import pytest
from l2m.cli import app
from l2m.options import OUTER_ONLY, build_config, config_options, field_comments
from l2m.pipeline.collect import CollectConfig
from l2m.pipeline.compare_sampling import CompareConfig
from l2m.pipeline.demo import DemoConfig
from l2m.pipeline.evaluate import EvalConfig
from l2m.pipeline.labels.backproject import LabelConfig
from l2m.pipeline.loop import LoopConfig
from l2m.pipeline.play import PlayConfig
from l2m.pipeline.reproduce import ReproduceConfig
from l2m.pipeline.stage import EXECUTION_HELP, is_execution
from l2m.pipeline.train import TrainConfig
from typer.main import get_command

COMMANDS = {"collect": CollectConfig, "label": LabelConfig, "train": TrainConfig, "evaluate": EvalConfig, "play": PlayConfig,
            "loop": LoopConfig, "compare-sampling": CompareConfig, "reproduce": ReproduceConfig}


def leaf_fields(cls: type, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], dataclasses.Field, type]]:
    """(path, field, owning class) of every non-dataclass field, recursing into nested configs (whose resume and
    overwrite belong to the outer command)."""
    hints = typing.get_type_hints(cls)
    leaves = []
    for f in dataclasses.fields(cls):
        if prefix and f.name in OUTER_ONLY and is_execution(f):
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            leaves += leaf_fields(hints[f.name], prefix + (f.name,))
        else:
            leaves.append((prefix + (f.name,), f, cls))
    return leaves


def as_option_default(value):
    if isinstance(value, tuple):
        return ",".join("inf" if isinstance(v, float) and math.isinf(v) else str(v) for v in value)
    return value


def params_by_flag(command: str) -> dict:
    params = {}
    for p in get_command(app).commands[command].params:
        for flag in [*p.opts, *p.secondary_opts]:
            params[flag] = p
    return params


@pytest.mark.parametrize("command", COMMANDS)
def test_every_config_field_has_an_option_with_its_default_and_help(command):
    cls = COMMANDS[command]
    params = params_by_flag(command)
    defaults = cls()
    for path, f, owner in leaf_fields(cls):
        flag = "--" + "-".join(path).replace("_", "-")
        assert flag in params, f"{cls.__name__}.{'.'.join(path)} has no option {flag}"
        param = params[flag]
        value = defaults
        for name in path:
            value = getattr(value, name)
        assert param.default == as_option_default(value), flag
        expected_help = EXECUTION_HELP[f.name] if is_execution(f) else field_comments(owner)[f.name]
        assert param.help == expected_help and expected_help, flag
        if isinstance(value, bool) and value:
            assert f"--no-{flag[2:]}" in params, f"{flag} defaults to on and cannot be turned off"


def test_the_options_at_their_defaults_build_the_default_config():
    for cls in (*COMMANDS.values(), DemoConfig):
        options = config_options(cls)
        assert build_config(cls, options, {o.param: o.cli_default for o in options}) == cls()


def test_execution_options_are_spelled_and_explained_the_same_on_every_command():
    seen: dict[str, set[str]] = {}
    for command in (*COMMANDS, "demo"):
        for flag, param in params_by_flag(command).items():
            if flag.lstrip("-") in (*EXECUTION_HELP, "quiet"):
                seen.setdefault(flag, set()).add(param.help)
    assert {"--workers", "--quiet", "--overwrite", "--threads", "--resume"} <= set(seen)
    assert all(len(helps) == 1 for flag, helps in seen.items() if flag != "--quiet"), seen
    for cls in COMMANDS.values():
        for _, f, _ in leaf_fields(cls):
            if is_execution(f):
                assert f.name in EXECUTION_HELP, f"{cls.__name__}.{f.name}: an execution field with its own spelling"


def test_a_nested_stage_offers_no_resume_or_overwrite_of_its_own():
    # loop always resumes its rounds' collect, label and train; an option saying otherwise would be ignored.
    flags = params_by_flag("loop")
    assert "--train-resume" not in flags and "--train-overwrite" not in flags and "--train-epochs" in flags


def test_a_field_without_a_help_comment_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Undocumented:
        steps: int = 3

    with pytest.raises(TypeError, match="Undocumented.steps: no help text"):
        config_options(Undocumented)


def test_tuple_options_parse_from_comma_separated_text():
    options = {o.param: o for o in config_options(EvalConfig)}
    assert options["damage_budgets"].parse("0, 20,inf") == (0.0, 20.0, math.inf)
    assert options["tasks"].parse("navigation") == ("navigation",)


def test_the_installed_command_and_cli_py_run_the_same_main():
    import importlib
    import tomllib
    from pathlib import Path

    import l2m.cli

    root = Path(__file__).resolve().parents[1]
    target = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]["l2m"]
    module, name = target.split(":")
    assert getattr(importlib.import_module(module), name) is l2m.cli.main
    assert "from l2m.cli import main" in (root / "cli.py").read_text()
