"""Typer options made from the fields of config dataclasses, so that a default and its help are written once.

`setting_options` gives a command every setting of some config dataclasses (`hodor_schemas.settings`): those
configs import nothing heavy, so they are imported here. `ConfigOptions` reads the precompute configs, which sit
beside torch, as source with `ast` without importing them, for `hodor --help` to stay fast: a field's literal
default becomes the option's default and its attribute docstring (the string literal right after the field) the
option's help; any other default, and the help of a field without a docstring, is given to
`ConfigOptions.__call__`. Every option made by `ConfigOptions` carries `config_field` (a `ConfigField`), from which
the tests check it against the imported dataclass.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import importlib.util
import inspect
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import typer

from hodor_schemas.errors import HodorError
from hodor_schemas.settings import Setting, default_of, settings

FROM_FIELD: Any = object()
"""Sentinel of `ConfigOptions.__call__`: take the default or the help from the field."""

_UNREADABLE = object()
"""A field default that is not a literal, so cannot be read without importing its module."""


@dataclass(frozen=True)
class ConfigField:
    """Where an option comes from: field `name` of class `cls` in `module`."""

    module: str
    cls: str
    name: str
    default_from_field: bool
    """False where the command gave its own default (None: the preset's value)."""
    help_from_field: bool
    """False where the command gave its own help (the field has no docstring)."""
    extra_help: str | None
    """Text the command adds after the docstring."""


@dataclass(frozen=True)
class _Field:
    default: Any
    """The literal default; `...` (required) where the field has none; `_UNREADABLE` otherwise."""
    doc: str | None
    """The attribute docstring, its whitespace folded into single spaces."""


@functools.cache
def _module_source(module: str) -> ast.Module:
    spec = importlib.util.find_spec(module)  # imports the parent packages only, whose __init__ files are light
    if spec is None or not spec.origin:
        raise ImportError(f"cannot locate the source of {module}")
    return ast.parse(Path(spec.origin).read_text(encoding="utf-8"), spec.origin)


@functools.cache
def dataclass_fields(module: str, cls: str) -> dict[str, _Field]:
    """The fields declared in the body of `cls` (not inherited ones), read from `module`'s source."""
    tree = _module_source(module)
    body = next((n.body for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls), None)
    if body is None:
        raise LookupError(f"{module} defines no class {cls}")
    fields = {}
    for stmt, after in zip(body, [*body[1:], None]):
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        doc = after.value.value if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) else None
        fields[stmt.target.id] = _Field(_literal(stmt.value), " ".join(doc.split()) if isinstance(doc, str) else None)
    return fields


def _literal(node: ast.expr | None) -> Any:
    if node is None:
        return ...
    try:
        return ast.literal_eval(node)
    except ValueError:
        return _UNREADABLE


class ConfigOptions:
    """`typer.Option`s for the fields of one config dataclass, named by module and class (not imported)."""

    def __init__(self, module: str, cls: str) -> None:
        self.module, self.cls = module, cls

    def __call__(self, name: str, *param_decls: str, default: Any = FROM_FIELD, help: str = FROM_FIELD,
                 extra_help: str | None = None) -> Any:
        """The option for field `name`: `param_decls` as for `typer.Option` (default: from the parameter's
        name), `default` and `help` replace the field's, `extra_help` follows the docstring."""
        found = dataclass_fields(self.module, self.cls).get(name)
        where = f"{self.module}.{self.cls}.{name}"
        if found is None:
            raise LookupError(f"{where} is not a field declared in the class body")
        if default is FROM_FIELD:
            if found.default is _UNREADABLE:
                raise ValueError(f"{where}: its default is not a literal; give the option's default")
            default_value = found.default
        else:
            default_value = default
        if help is FROM_FIELD:
            if found.doc is None:
                raise ValueError(f"{where} has no docstring; give the option's help")
            text = found.doc if extra_help is None else f"{found.doc} {extra_help}"
        elif extra_help is not None:
            raise TypeError(f"{where}: extra_help follows the docstring, so it cannot go with an explicit help")
        else:
            text = help
        option = typer.Option(default_value, *param_decls, help=text)
        option.config_field = ConfigField(self.module, self.cls, name, default is FROM_FIELD, help is FROM_FIELD, extra_help)
        return option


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


def setting_options(*classes: type, optional: frozenset[str] = frozenset()) -> Callable:
    """Decorator of a command taking a `settings: SettingValues` parameter: the command also takes every setting of
    the dataclasses `classes` as an option, with the field's default and help, and receives their values in
    `settings`. A required field is a required option, unless named in `optional` (the command then requires it
    where it needs it). Tuples of integers are given comma-separated (a-b for a range), tuples of texts by repeating
    the option."""

    def decorate(command: Callable) -> Callable:
        own = inspect.signature(command)
        hints = typing.get_type_hints(command)
        # typer hands a parameter annotated typer.Context the command's context, which tells what the user gave.
        params = [inspect.Parameter("settings_context", inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context)]
        owners: dict[str, type] = {}
        converters: dict[str, Callable[[Any], Any]] = {}
        for cls in classes:
            for field, kind, setting in settings(cls):
                if field.name in owners or field.name in own.parameters:
                    raise TypeError(f"{cls.__name__}.{field.name}: another option of {command.__name__} has that name")
                owners[field.name] = cls
                decls = _declaration(field.name, kind, setting)
                annotation, default, convert = _option_type(kind, default_of(field), field.name in optional, decls.split("/")[0])
                if convert is not None:
                    converters[field.name] = convert
                option = typer.Option(default, decls, help=setting.help)
                params.append(inspect.Parameter(field.name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=annotation))

        # The command's own options after the settings; keyword-only, as the settings are.
        params += [p.replace(annotation=hints.get(p.name, p.annotation), kind=inspect.Parameter.KEYWORD_ONLY)
                   for p in own.parameters.values() if p.name != "settings"]

        @functools.wraps(command)
        def with_settings(**kwargs: Any) -> Any:
            ctx = kwargs.pop("settings_context")
            # Compared by name: typer may bring its own copy of click, with its own ParameterSource enum.
            given = frozenset(name for name in owners if getattr(ctx.get_parameter_source(name), "name", None) == "COMMANDLINE")
            values = {name: converters[name](kwargs.pop(name)) if name in converters else kwargs.pop(name) for name in owners}
            return command(settings=SettingValues(values, given, owners), **kwargs)

        with_settings.__signature__ = own.replace(parameters=params)
        with_settings.__annotations__ = {p.name: p.annotation for p in params}
        return with_settings

    return decorate


def _option_type(kind: Any, default: Any, optional: bool, flag: str) -> tuple[Any, Any, Callable[[Any], Any] | None]:
    """(annotation, default, converter of the given value or None) of a setting of type `kind` on the CLI."""
    required = default is dataclasses.MISSING
    if typing.get_origin(kind) is tuple:
        item = typing.get_args(kind)[0]
        if item is int:
            return Optional[str], None, lambda text: default if text is None else parse_ints(text, flag)
        return Optional[list[str]], None, lambda items: default if items is None else tuple(items)
    if required:
        return (Optional[kind], None, None) if optional else (kind, ..., None)
    return kind, default, None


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
