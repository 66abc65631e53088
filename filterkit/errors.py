"""Errors that filterkit reports to its users.

Every error a user can cause (a malformed recipe, an unknown component, a corrupt image, a checkpoint of another
recipe) is a :class:`FilterkitError`. The CLI prints its message and exits with status 2, without a traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path


class FilterkitError(Exception):
    """Base class of the errors filterkit reports to its users."""

    def user_message(self) -> str:
        """The message and its notes (``add_note``: where it was raised), without the worker's traceback that a
        DataLoader worker process puts before it when it raises the error again in the main process."""
        text = str(self)
        marker = f"{type(self).__module__}.{type(self).__qualname__}: "
        if "\nOriginal Traceback" in text and marker in text:  # what came before it, e.g. the stage, is kept
            text = text.split("Caught ", 1)[0] + text.rsplit(marker, 1)[1].rstrip()
        return "\n".join([text, *getattr(self, "__notes__", ())])


@dataclass(frozen=True)
class RecipeIssue:
    """One problem in a recipe: where it is and what is wrong.

    Attributes:
        file: the recipe file the offending value comes from (after ``extends``), or None.
        line: 1-based line in ``file``, or None when the value has no line (a missing field of a mapping
            whose own line is unknown).
        loc: dotted field path, e.g. ``model.backbone.args.depth`` or ``stages.1.lr``.
        message: what is wrong and what was expected.
    """

    file: Path | None
    line: int | None
    loc: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}: " if self.file and self.line else (f"{self.file}: " if self.file else "")
        return f"{where}{self.loc}: {self.message}" if self.loc else f"{where}{self.message}"


class RecipeError(FilterkitError):
    """A recipe that cannot be used; carries every issue found, each with its location."""

    def __init__(self, issues: Iterable[RecipeIssue]):
        self.issues = list(issues)
        super().__init__("\n".join(str(i) for i in self.issues))

    def located(self, path: str | Path | None) -> RecipeError:
        """The same issues, those without a file put at their field's line in the recipe ``path`` (checks after
        validation know the field, their caller knows the file); itself when ``path`` is None."""
        if path is None:
            return self
        from filterkit.recipe.load import value_location  # the recipe reader raises these errors itself

        def locate(issue: RecipeIssue) -> RecipeIssue:
            if issue.file is not None:
                return issue
            file, line = value_location(path, issue.loc) if issue.loc else (None, None)
            return replace(issue, file=file or Path(path), line=line)

        located = RecipeError([locate(i) for i in self.issues])
        for note in getattr(self, "__notes__", ()):  # where it was raised, e.g. in a stage's validation
            located.add_note(note)
        return located


def close_matches(name: str, choices: Iterable[str]) -> list[str]:
    """Registered names that look like ``name`` (``difflib``), best first."""
    return difflib.get_close_matches(name, list(choices), n=3, cutoff=0.5)


class ComponentNotFound(FilterkitError, KeyError):
    """No plugin of a group is registered under a name; suggests close matches."""

    def __init__(self, group: str, name: str, registered: Iterable[str], why: str = ""):
        self.group, self.name, self.registered, self.why = group, name, sorted(registered), why
        self.suggestions = close_matches(name, self.registered)
        super().__init__(self.describe())

    def describe(self, kind: str | None = None) -> str:
        """The message, naming the component ``kind`` (e.g. ``backbone``) or the entry-point group, and why a
        plugin of that name is installed but not found (``why``), where the registry knows."""
        what = f"unknown {kind} {self.name!r}" if kind else f"No 'filterkit.{self.group}' plugin named {self.name!r}"
        hint = f"; did you mean {' or '.join(repr(s) for s in self.suggestions)}?" if self.suggestions else ""
        why = f" ({self.why})" if self.why else ""
        return f"{what}{why}{hint or '.'} Registered: {', '.join(self.registered) or '(none)'}"

    def __str__(self) -> str:  # KeyError would quote the message
        return self.describe()


class PluginLoadError(FilterkitError):
    """A registered plugin could not be imported or does not satisfy the plugin contract."""


class PluginArgsError(PluginLoadError, ValueError):
    """Arguments given to a plugin's ``Args`` outside a recipe (a component a plugin builds itself) do not validate
    (a ``ValueError`` too, as pydantic's ``ValidationError`` is)."""


class FrameSizeError(FilterkitError, ValueError):
    """Frames of a size a component does not run on (a correlation pyramid deeper than its grid allows): raised by a
    plugin for its own limit, said by filterkit with the stage or the command and the frame size."""


class PluginConflict(FilterkitError):
    """Two distributions register the same name in the same entry-point group."""


class DataError(FilterkitError):
    """Input data that cannot be used: a missing or corrupt file, a clip too short, missing calibration."""


class VideoEnded(DataError):
    """A video that ends before the frame count its container reports (an estimate in some containers)."""


class CheckpointError(FilterkitError):
    """A checkpoint that cannot be loaded into the model at hand."""
