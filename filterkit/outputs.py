"""The output folders of the commands, made before any work starts."""

from __future__ import annotations

from pathlib import Path

from filterkit.errors import FilterkitError


def output_folder(path: str | Path, what: str) -> Path:
    """Creates the folder ``path`` (and its parents) if missing and returns it.

    Args:
        path: the folder.
        what: how the caller names it in messages, e.g. ``--out``.

    Raises:
        FilterkitError: ``path`` (or a parent) is a file, or the folder cannot be created.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise FilterkitError(f"{what} {path}: exists and is not a folder") from None
    except OSError as exc:
        raise FilterkitError(f"{what} {path}: cannot be created ({exc.strerror})") from None
    return path
