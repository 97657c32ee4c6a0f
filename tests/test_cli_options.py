"""Options made from config fields (`hodor_cli.options`, the plugin's config): their defaults and help are the fields' own."""

import dataclasses
import importlib
import inspect
import re
import typing

import pytest
import typer.main
from typer.testing import CliRunner

from hodor_cli import precompute_cmd, train_cmd  # noqa: F401  (registers the train command)
from hodor_cli.base import app
from hodor_cli.options import ConfigOptions, SettingValues, setting_options
from hodor_schemas.settings import POLICY, default_of, setting, settings
from hodor_train.config import InputsConfig, PolicyConfig, TrainConfig
from lerobot_policy_hodor.configuration_hodor import HodorConfig

PRECOMPUTE = ("hodor_pre.precompute_config:PrecomputeConfig", "hodor_pre.precompute_config:ExecutorConfig")
TRAIN_SETTINGS = (InputsConfig, PolicyConfig, TrainConfig)


def imported(path: str) -> type:
    module, cls = path.split(":")
    return getattr(importlib.import_module(module), cls)


def docstring(cls: type, name: str) -> str | None:
    """Field `name`'s attribute docstring, found in the class's source text (by a pattern, not the options' ast)."""
    match = re.search(rf'^[ \t]+{name}: [^\n]*\n[ \t]+"""(.*?)"""', inspect.getsource(cls), re.M | re.S)
    return " ".join(match[1].split()) if match else None


def click_params(command: str) -> dict:
    return {p.name: p for p in typer.main.get_command(app).commands[command].params}


def test_precompute_options_have_their_fields_defaults_and_help():
    params = click_params("precompute")
    rows = [(params[name], p.default.config_field) for name, p in inspect.signature(precompute_cmd.precompute).parameters.items()
            if getattr(p.default, "config_field", None) is not None]
    assert len(rows) > 10
    for option, source in rows:
        cls = imported(f"{source.module}:{source.cls}")
        field = {f.name: f for f in dataclasses.fields(cls)}[source.name]
        required = field.default is dataclasses.MISSING
        if source.default_from_field:
            assert option.required == required and (required or option.default == field.default), option.name
        else:
            assert option.default is None, option.name  # unset: the preset's value
        if source.help_from_field:
            doc = docstring(cls, source.name)
            assert doc and option.help == (doc if source.extra_help is None else f"{doc} {source.extra_help}"), option.name
        else:
            assert docstring(cls, source.name) is None, f"{option.name}: the field has a docstring, use it"


def test_precompute_options_named_like_fields_are_made_from_them():
    fields = {f.name for path in PRECOMPUTE for f in dataclasses.fields(imported(path))}
    hand_written = [
        name for name, p in inspect.signature(precompute_cmd.precompute).parameters.items()
        if name in fields and name != "device" and getattr(p.default, "config_field", None) is None
    ]  # precompute's --device may be auto, resolved by the CLI
    assert not hand_written


def test_every_training_setting_is_an_option_of_hodor_train_and_of_the_plugin():
    """Both surfaces are made from the fields: each setting reaches both with the field's default and help."""
    params, plugin = click_params("train"), {f.name: f for f in dataclasses.fields(HodorConfig)}
    names = [(field, kind, setting) for cls in TRAIN_SETTINGS for field, kind, setting in settings(cls)]
    assert len(names) > 30
    for field, kind, setting in names:
        option = params[field.name]
        assert option.help == setting.help and setting.help, field.name
        default = default_of(field)
        if default is dataclasses.MISSING:
            assert option.required or field.name == "cache", field.name  # a resumed run has its own cache
        elif typing.get_origin(kind) is tuple:
            assert option.default is None and not option.required, field.name  # unset: the field's default
        else:
            assert option.default == default, field.name
        if setting.lerobot == POLICY:
            assert plugin[field.name].default == default, field.name
            assert plugin[field.name].metadata["custom_args"]["help"] == setting.help.replace("%", "%%"), field.name
        else:
            # Not made from the setting: LeRobot's own option (or the plugin's own cache field) carries it.
            assert field.name not in plugin or "custom_args" not in plugin[field.name].metadata, field.name
    assert getattr(HodorConfig(), "horizon") == PolicyConfig.__dataclass_fields__["horizon"].default


def test_a_new_setting_reaches_a_command_by_its_declaration_alone():
    @dataclasses.dataclass
    class Knobs:
        speed: float = setting(0.5, help="How fast.")
        widths: tuple[int, ...] = setting((), help="Some widths.")
        names: tuple[str, ...] = setting((), help="Some names.")
        quiet: bool = setting(False, help="Say less.")
        hidden: int = 3

    seen = {}
    toy = typer.Typer()

    @toy.command()
    @setting_options(Knobs)
    def run(settings: SettingValues, verbose: bool = typer.Option(False, "--verbose")) -> None:
        seen.update(settings.of(Knobs), given=settings.given, verbose=verbose)

    runner = CliRunner()
    assert "How fast." in runner.invoke(toy, ["--help"]).output and "--hidden" not in runner.invoke(toy, ["--help"]).output
    done = runner.invoke(toy, ["--speed", "2", "--widths", "4,2,3-5", "--names", "a", "--names", "b", "--quiet", "--verbose"])
    assert done.exit_code == 0, done.output
    assert seen == {"speed": 2.0, "widths": (4, 2, 3, 4, 5), "names": ("a", "b"), "quiet": True,
                    "given": {"speed", "widths", "names", "quiet"}, "verbose": True}
    runner.invoke(toy, [])
    assert seen["speed"] == 0.5 and seen["widths"] == () and seen["names"] == () and seen["given"] == frozenset()
    bad = runner.invoke(toy, ["--widths", "4,x"])
    assert bad.exit_code != 0 and "--widths '4,x' is not a list of integers" in str(bad.exception)


def test_what_the_source_cannot_give_must_be_given():
    options = ConfigOptions("hodor_pre.precompute_config", "PrecomputeConfig")
    with pytest.raises(ValueError, match="no docstring"):
        options("preset")
    with pytest.raises(ValueError, match="not a literal"):
        options("backbone")
    with pytest.raises(LookupError):
        options("no_such_field")
    assert options("backbone", default=None).config_field.default_from_field is False
