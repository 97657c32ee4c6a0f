"""Writing output files so that an interrupted run never leaves a partial one where a finished one belongs, and
reading the toolkit's own JSON files back.

Every output of the toolkit (results, reports, plots, drawings, videos, checkpoint folders) is written under a
temporary name beside its destination and moved into place only once complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import HodorError, describe


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside `path` (same suffix, so writers pick the format) renamed onto it on success.

    The parent folder is created; on an exception the temporary file is removed and `path` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def writable(option: str, path: str | Path) -> Iterator[None]:
    """A destination the user cannot write to (a file where a folder should be, no permission), met by the
    writes inside the block, as a one-line HodorError naming the option that gave it."""
    try:
        yield
    except IsADirectoryError:
        raise HodorError(f"cannot write {option} {path}: it is a folder; pass a file path") from None
    except (FileExistsError, NotADirectoryError):  # mkdir of its folder, or a write through it, met a file
        raise HodorError(f"cannot write {option} {path}: a file stands where one of its folders should be; pass a path in a folder") from None
    except PermissionError:
        raise HodorError(f"cannot write {option} {path}: permission denied; pass a path in a folder you can write to") from None


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: str | Path, obj: Any, indent: int = 2) -> None:
    write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


def replace_dir(tmp: str | Path, dest: str | Path) -> None:
    """Move a fully written folder into place, so an interrupted save never leaves a half-written one. A kill at
    any point leaves `dest` or `dest.old` complete (`settle_dir` puts the latter back)."""
    tmp, dest = Path(tmp), Path(dest)
    old = dest.with_name(dest.name + ".old")
    # A `dest.old` still here is what a kill after the second rename left (whole or partly removed): `dest` has
    # replaced it, and the rename below could not go over it.
    shutil.rmtree(old, ignore_errors=True)
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    if old.exists():
        shutil.rmtree(old)


def settle_dir(dest: str | Path) -> None:
    """Undo what a kill between `replace_dir`'s two renames leaves: `dest` gone and `dest.old`, the complete
    folder it was replacing, still there; that folder goes back in place (the new one was never in place)."""
    dest = Path(dest)
    old = dest.with_name(dest.name + ".old")
    if not dest.exists() and old.is_dir():
        old.rename(dest)


def read_json(path: str | Path, fix: str) -> Any:
    """The JSON value in `path`; a file that is missing or not JSON (damaged, truncated, hand-edited) is a
    one-line HodorError that ends in `fix`."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise HodorError(f"{path} does not exist: {fix}") from None
    except OSError as exc:  # a folder, no permission
        raise HodorError(f"{path} cannot be read ({describe(exc, 80)}): {fix}") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise HodorError(f"{path} is not valid JSON ({describe(exc, 80)}): {fix}") from None
