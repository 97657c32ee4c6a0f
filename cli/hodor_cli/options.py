"""Typer options made from the fields of config dataclasses, so that a default and its help are written once.

A field's default becomes the option's default and its attribute docstring (the string literal right after
the field) becomes the option's help. The config modules are read as source with `ast`, located by
`importlib.util.find_spec` and never imported: some of them import torch, and `hodor --help` must stay fast.
So a default is read only where it is a literal; any other default (a constant, a `field(default_factory=...)`)
must be given to `ConfigOptions.__call__`, and so must the help of a field without a docstring of its own
(inherited fields included).

Every option made here carries `config_field` (a `ConfigField`), from which the tests check it against the
imported dataclass.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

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
