"""Typer options made from the fields of config dataclasses, so that a default and its help are written once.

`setting_options` gives a command the settings of some config dataclasses (`hodor_schemas.settings`). Those
configs import nothing heavy (the precompute ones sit apart from the models' code for that), so they are imported
here and `hodor --help` stays fast.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Optional

import typer

from hodor_schemas.errors import HodorError
from hodor_schemas.settings import Setting, default_of, settings

@dataclass(frozen=True)
class SettingValues:
    """The settings a command took (`setting_options`): every setting's value, and which the user gave."""

    values: dict[str, Any]
    """Field name -> value (the field's default where not given; None for an optional required field not given)."""
    given: frozenset[str]
    """The fields given on the command line."""
    owners: dict[str, type]
    """Field name -> the config dataclass declaring it."""

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def of(self, cls: type) -> dict[str, Any]:
        """The values of `cls`'s settings, as keywords of `cls`."""
        return {name: value for name, value in self.values.items() if self.owners[name] is cls}


def _declaration(name: str, kind: Any, setting: Setting) -> str:
    """The option of field `name` on the `hodor` CLI, as typer declares it (`--x`, a bool's `--x/--no-x`)."""
    dashed = name.replace("_", "-")
    return setting.flag or (f"--{dashed}/--no-{dashed}" if kind is bool else f"--{dashed}")


def setting_options(*classes: type, optional: frozenset[str] = frozenset(), only: frozenset[str] | None = None,
                    preset_note: Callable[[type, str], str | None] | None = None) -> Callable:
    """Decorator of a command taking a `settings: SettingValues` parameter: the command also takes every setting of
    the dataclasses `classes` (those named in `only`, where given) as an option, with the field's default and help,
    and receives their values in `settings`. A required field is a required option, unless named in `optional` (the
    command then requires it where it needs it). Where `preset_note(cls, name)` gives a text, the setting's default
    is a preset's: the option says the text after its help, and the command receives None unless it was given.
    Tuples of integers are given comma-separated (a-b for a range), tuples of texts by repeating the option, a side
    or (h, w) (`int | tuple[int, int]`) as one side."""

    def decorate(command: Callable) -> Callable:
        own = inspect.signature(command)
        hints = typing.get_type_hints(command)
        # typer hands a parameter annotated typer.Context the command's context, which tells what the user gave.
        context = inspect.Parameter("settings_context", inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context)
        setting_params: list[inspect.Parameter] = []
        owners: dict[str, type] = {}
        converters: dict[str, Callable[[Any], Any]] = {}
        from_preset: set[str] = set()
        for cls in classes:
            for field, kind, setting in settings(cls):
                if only is not None and field.name not in only:
                    continue
                if field.name in owners or field.name in own.parameters:
                    raise TypeError(f"{cls.__name__}.{field.name}: another option of {command.__name__} has that name")
                owners[field.name] = cls
                decls = _declaration(field.name, kind, setting)
                note = preset_note(cls, field.name) if preset_note else None
                if note is None:
                    annotation, default, convert = _option_type(kind, default_of(field), field.name in optional, decls.split("/")[0])
                else:
                    from_preset.add(field.name)
                    # Not given, it is None whatever the option's default (with_settings); a flag stays a flag.
                    annotation, default, convert = _option_type(kind, False if kind is bool else None, True, decls.split("/")[0])
                if convert is not None:
                    converters[field.name] = convert
                option = typer.Option(default, decls, help=setting.help if note is None else f"{setting.help} {note}",
                                      show_default=note is None)
                setting_params.append(inspect.Parameter(field.name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=annotation))
        missing = sorted((only or set()) - set(owners))
        if missing:
            raise TypeError(f"{command.__name__}: {', '.join(missing)} is no setting of {', '.join(c.__name__ for c in classes)}")

        # The command's own options (what it reads and writes) before the settings; keyword-only, as the settings are.
        params = [context, *(p.replace(annotation=hints.get(p.name, p.annotation), kind=inspect.Parameter.KEYWORD_ONLY)
                             for p in own.parameters.values() if p.name != "settings"), *setting_params]

        @functools.wraps(command)
        def with_settings(**kwargs: Any) -> Any:
            ctx = kwargs.pop("settings_context")
            # Compared by name: typer may bring its own copy of click, with its own ParameterSource enum.
            given = frozenset(name for name in owners if getattr(ctx.get_parameter_source(name), "name", None) == "COMMANDLINE")
            values = {name: converters[name](kwargs.pop(name)) if name in converters else kwargs.pop(name) for name in owners}
            values.update({name: None for name in from_preset - given})
            return command(settings=SettingValues(values, given, owners), **kwargs)

        with_settings.__signature__ = own.replace(parameters=params)
        with_settings.__annotations__ = {p.name: p.annotation for p in params}
        return with_settings

    return decorate


def _option_type(kind: Any, default: Any, optional: bool, flag: str) -> tuple[Any, Any, Callable[[Any], Any] | None]:
    """(annotation, default, converter of the given value or None) of a setting of type `kind` on the CLI."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        members = [k for k in typing.get_args(kind) if k is not type(None)]
        # A side or (h, w) is one side on the command line; `X | None` is X, None where the option is left out.
        kind = int if int in members and all(k is int or typing.get_origin(k) is tuple for k in members) else members[0]
    if typing.get_origin(kind) is tuple:
        item = typing.get_args(kind)[0]
        if item is int:
            return Optional[str], None, lambda text: default if text is None else parse_ints(text, flag)
        return Optional[list[str]], None, lambda items: default if items is None else tuple(items)
    if default is dataclasses.MISSING:
        return (Optional[kind], None, None) if optional else (kind, ..., None)
    return (Optional[kind] if default is None else kind), default, None


def parse_ints(text: str, flag: str) -> tuple[int, ...]:
    """'0,2,5-7' -> (0, 2, 5, 6, 7), in the order given; '' -> ()."""
    out: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",")):
            if "-" in part[1:]:
                a, b = part.split("-")
                out += range(int(a), int(b) + 1)
            elif part:
                out.append(int(part))
    except ValueError:
        raise HodorError(f"{flag} {text!r} is not a list of integers like 0,2,5-7") from None
    return tuple(out)
