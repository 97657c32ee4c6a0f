"""Options made from config fields (`hodor_cli.options`): their defaults and help are the fields' own."""

import dataclasses
import importlib
import inspect
import re

import pytest
import typer.main

from hodor_cli import precompute_cmd, train_cmd
from hodor_cli.base import app
from hodor_cli.options import ConfigOptions

COMMANDS = {"train": train_cmd.train, "precompute": precompute_cmd.precompute}
CONFIGS = {"train": ("hodor_train.config:TrainConfig", "hodor_train.config:PolicyConfig"), "precompute": ("hodor_pre.config:PrecomputeConfig", "hodor_pre.config:ExecutorConfig")}
OWN = {"train": {"cameras"}, "precompute": {"device"}}
"""Options named like a field that are not that field: train's --cameras picks cameras of the cache by name,
precompute's --device may be auto, resolved by the CLI."""


def imported(path: str) -> type:
    module, cls = path.split(":")
    return getattr(importlib.import_module(module), cls)


def docstring(cls: type, name: str) -> str | None:
    """Field `name`'s attribute docstring, found in the class's source text (by a pattern, not the options' ast)."""
    match = re.search(rf'^[ \t]+{name}: [^\n]*\n[ \t]+"""(.*?)"""', inspect.getsource(cls), re.M | re.S)
    return " ".join(match[1].split()) if match else None


def generated(command: str):
    """(click option, ConfigField) of each option of `command` made from a field."""
    params = {p.name: p for p in typer.main.get_command(app).commands[command].params}
    for name, parameter in inspect.signature(COMMANDS[command]).parameters.items():
        source = getattr(parameter.default, "config_field", None)
        if source is not None:
            yield params[name], source


@pytest.mark.parametrize("command", COMMANDS)
def test_generated_options_have_their_fields_defaults_and_help(command):
    rows = list(generated(command))
    assert len(rows) > 10
    for option, source in rows:
        cls = imported(f"{source.module}:{source.cls}")
        field = {f.name: f for f in dataclasses.fields(cls)}[source.name]
        required = field.default is dataclasses.MISSING
        if source.default_from_field:
            assert option.required == required and (required or option.default == field.default), option.name
        else:
            assert option.default is None, option.name  # unset: the preset's value (or, on resume, the run's)
        if source.help_from_field:
            doc = docstring(cls, source.name)
            assert doc and option.help == (doc if source.extra_help is None else f"{doc} {source.extra_help}"), option.name
        else:
            assert docstring(cls, source.name) is None, f"{option.name}: the field has a docstring, use it"


@pytest.mark.parametrize("command", COMMANDS)
def test_options_named_like_fields_are_made_from_them(command):
    fields = {f.name for path in CONFIGS[command] for f in dataclasses.fields(imported(path))}
    hand_written = [
        name for name, p in inspect.signature(COMMANDS[command]).parameters.items()
        if name in fields and name not in OWN[command] and getattr(p.default, "config_field", None) is None
    ]
    assert not hand_written


def test_what_the_source_cannot_give_must_be_given():
    options = ConfigOptions("hodor_pre.config", "PrecomputeConfig")
    with pytest.raises(ValueError, match="no docstring"):
        options("preset")
    with pytest.raises(ValueError, match="not a literal"):
        options("backbone")
    with pytest.raises(LookupError):
        options("no_such_field")
    assert options("backbone", default=None).config_field.default_from_field is False
