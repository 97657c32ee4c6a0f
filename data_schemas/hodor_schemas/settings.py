"""Settings: the fields of config dataclasses that a user sets, each declared once, with its help.

A field made by `setting` carries its help and how each surface names it in its metadata. The `hodor` CLI
(`hodor_cli.options`) and the LeRobot policy plugin (`lerobot_policy_hodor.configuration_hodor`) build their
options from these fields, so a setting's default and help are written in one place. A field made without
`setting` (a policy's input widths, resolved from the cache) is no option of any surface.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import MISSING, dataclass
from typing import Any

POLICY = "policy"
"""`Setting.lerobot` of a setting that LeRobot's commands take as `--policy.NAME`, with this default and help."""


@dataclass(frozen=True)
class Setting:
    """What the metadata of a setting's field holds (`setting_of`)."""

    help: str
    """One paragraph for a user, naming other settings by their field names (each surface has its own flags)."""
    flag: str | None
    """The `hodor` CLI's declaration when it is not `--NAME` (`--NAME/--no-NAME` for a bool): `--hidden`,
    `--state/--no-state`."""
    lerobot: str | None
    """`POLICY`: LeRobot's commands take it as `--policy.NAME`; another text: the option of LeRobot's commands that
    carries it instead (`--steps`, `--policy.device`); None: LeRobot's commands do not take it."""


def setting(default: Any = MISSING, *, help: str, factory: Any = MISSING, flag: str | None = None,
            lerobot: str | None = POLICY) -> Any:
    """A dataclass field that is a user's setting: `default` (or `factory`, for a mutable default), its `help`,
    and its names on the surfaces that do not derive them (see `Setting`)."""
    return dataclasses.field(default=default, default_factory=factory,
                             metadata={"setting": Setting(" ".join(help.split()), flag, lerobot)})


def setting_of(field: dataclasses.Field) -> Setting | None:
    """The field's `Setting`; None for a field that is no setting."""
    return field.metadata.get("setting")


def settings(cls: type) -> list[tuple[dataclasses.Field, type, Setting]]:
    """(field, resolved type, Setting) of every setting of the dataclass `cls`, in declaration order."""
    hints = typing.get_type_hints(cls)
    return [(f, hints[f.name], setting_of(f)) for f in dataclasses.fields(cls) if setting_of(f) is not None]


def default_of(field: dataclasses.Field) -> Any:
    """The field's default value (a fresh one for a factory); MISSING for a required field."""
    return field.default_factory() if field.default_factory is not MISSING else field.default
