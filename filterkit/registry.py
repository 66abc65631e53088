"""The plugin registry: components found through Python entry points.

Every concrete component (a backbone, a head, a predict step, a dataset...) is a class registered under one of the
entry-point groups in :data:`GROUPS`, by filterkit's own ``pyproject.toml`` exactly as by a third-party package::

    [project.entry-points."filterkit.backbones"]
    my_backbone = "my_package.backbone:MyBackbone"

A plugin class declares its arguments as a pydantic model in the class attribute ``Args`` and is built as
``cls(args, **context)``, where ``context`` holds what the pipeline knows (channel counts, number of classes...).

Discovery never imports a plugin: listing names reads entry-point metadata only. A plugin is imported when it is first
asked for; an import that fails is reported with its distribution and error, and the other plugins keep working.
Setting ``FILTERKIT_DISABLE_PLUGIN_AUTOLOAD=1`` keeps only filterkit's own plugins.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cache
from importlib import metadata
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from filterkit.errors import ComponentNotFound, PluginArgsError, PluginConflict, PluginLoadError, close_matches

GROUPS = (
    "backbones",
    "seg_heads",
    "depth_heads",
    "pose_heads",
    "flow_heads",
    "predict_steps",
    "fusions",
    "flow_teachers",
    "datasets",
)
GROUP_PREFIX = "filterkit."
FIRST_PARTY = "filterkit"
AUTOLOAD_ENV = "FILTERKIT_DISABLE_PLUGIN_AUTOLOAD"


class PluginArgs(BaseModel):
    """Base of every plugin's ``Args`` model: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@cache
def nested_component(group: str) -> type[PluginArgs]:
    """The type of a plugin argument that names another component of ``group``, written ``{name, args}`` as in a
    recipe (e.g. a flow head's classical start, a ``flow_teachers`` plugin). The name and the arguments are checked
    when the recipe is validated, with the arguments' errors at ``args.<field>``; the plugin builds it with
    :func:`build`."""

    class NestedComponent(PluginArgs):
        name: str
        args: dict[str, Any] = {}

        @model_validator(mode="after")
        def _registered_with_valid_args(self) -> NestedComponent:
            try:
                args_model = get(group, self.name).Args
            except (ComponentNotFound, PluginConflict, PluginLoadError) as exc:
                raise ValueError(exc.describe() if isinstance(exc, ComponentNotFound) else str(exc)) from None
            try:
                args_model.model_validate(self.args)
            except ValidationError as exc:
                raise ValueError("; ".join(f"args.{'.'.join(map(str, e['loc']))}: {e['msg'][:1].lower()}{e['msg'][1:]}"
                                           for e in exc.errors())) from None
            return self

    name = f"_Nested_{group}"  # a global of this module, so that its instances pickle (DataLoader workers)
    NestedComponent.__name__ = NestedComponent.__qualname__ = name
    globals()[name] = NestedComponent
    return NestedComponent


@dataclass(frozen=True)
class PluginEntry:
    """One registered entry point, not imported.

    Attributes:
        group: short group name, e.g. ``backbones``.
        name: registered name, e.g. ``resnet18``.
        target: ``module:attribute`` the entry point points at.
        distribution: the distribution (pip package) that registers it.
    """

    group: str
    name: str
    target: str
    distribution: str

    def describe(self) -> str:
        return f"{self.name} = {self.target!r} (distribution {self.distribution!r}, group '{GROUP_PREFIX}{self.group}')"


#: the distribution of an entry point whose package metadata names none
UNKNOWN_DISTRIBUTION = "<unknown distribution>"


def _distribution_name(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    name = dist.metadata["Name"] if dist is not None else None  # None too where its METADATA has no Name
    return name if name else UNKNOWN_DISTRIBUTION


class Registry:
    """Entry-point discovery with lazy, cached, failure-tolerant loading.

    Args:
        entry_points: the discovery function (``importlib.metadata.entry_points``); tests may pass another.
        autoload: load third-party plugins too; default: unless ``FILTERKIT_DISABLE_PLUGIN_AUTOLOAD=1``.
    """

    def __init__(self, entry_points: Callable[..., Iterable[metadata.EntryPoint]] | None = None,
                 autoload: bool | None = None):
        self._entry_points = entry_points or metadata.entry_points
        self.autoload = os.environ.get(AUTOLOAD_ENV, "") not in ("1", "true", "yes") if autoload is None else autoload
        self._entries: dict[str, dict[str, list[PluginEntry]]] | None = None
        self._eps: dict[PluginEntry, metadata.EntryPoint] = {}
        self._loaded: dict[tuple[str, str], type] = {}
        self._errors: dict[tuple[str, str], str] = {}
        self._disabled: set[tuple[str, str, str]] = set()  # (group, name, distribution) left out by the switch

    def _discover(self) -> dict[str, dict[str, list[PluginEntry]]]:
        if self._entries is None:
            self._entries = {}
            for group in GROUPS:
                by_name: dict[str, list[PluginEntry]] = {}
                for ep in self._entry_points(group=GROUP_PREFIX + group):
                    entry = PluginEntry(group, ep.name, ep.value, _distribution_name(ep))
                    if not self.autoload and entry.distribution != FIRST_PARTY:
                        self._disabled.add((group, ep.name, entry.distribution))
                        continue
                    claims = by_name.setdefault(ep.name, [])
                    if entry not in claims:  # one distribution seen twice on sys.path is one claim
                        claims.append(entry)
                        self._eps[entry] = ep
                self._entries[group] = by_name
        return self._entries

    def _check_group(self, group: str) -> None:
        if group not in GROUPS:
            raise ComponentNotFound("groups", group, GROUPS)

    def names(self, group: str) -> list[str]:
        """Registered names of a group, sorted; imports nothing."""
        self._check_group(group)
        return sorted(self._discover()[group])

    def entries(self, group: str) -> list[PluginEntry]:
        """Every claim of a group (a conflicting name appears once per claiming distribution); imports nothing."""
        self._check_group(group)
        return [e for name in self.names(group) for e in self._discover()[group][name]]

    def unknown_groups(self) -> dict[str, list[PluginEntry]]:
        """Entry points in a ``filterkit.*`` group that filterkit does not have (a misspelt group, whose plugins are
        never found), by the full group name; imports nothing."""
        known = {GROUP_PREFIX + group for group in GROUPS}
        found: dict[str, list[PluginEntry]] = {}
        for group in sorted(self._entry_points().groups):  # ``.groups``: Python 3.11's and 3.12's results alike
            if group.startswith(GROUP_PREFIX) and group not in known:
                entries = [PluginEntry(group, ep.name, ep.value, _distribution_name(ep))
                           for ep in self._entry_points(group=group)]
                entries = [e for e in entries if self.autoload or e.distribution == FIRST_PARTY]
                if entries:
                    found[group] = entries
        return found

    def conflicts(self) -> list[PluginConflict]:
        """One error per name that two or more distributions claim in one group."""
        return [
            _conflict(claims)
            for group in GROUPS
            for claims in self._discover()[group].values()
            if len(claims) > 1
        ]

    def not_found(self, group: str, name: str) -> ComponentNotFound:
        """The error for ``name``, which ``group`` does not have, with the reason where an installed plugin of that
        name is not found: third-party loading is off, or its package registers it in a misspelt group."""
        self._discover()
        switch = f"{AUTOLOAD_ENV}=1" if os.environ.get(AUTOLOAD_ENV) else "autoload=False"
        why = [f"{dist!r} registers it, but {switch} turns third-party plugins off"
               for g, n, dist in sorted(self._disabled) if (g, n) == (group, name)]
        why += [f"{e.distribution!r} registers it in the group {misspelt!r}, which filterkit does not have"
                for misspelt, entries in self.unknown_groups().items() for e in entries
                if e.name == name and close_matches(misspelt, [GROUP_PREFIX + group])]
        return ComponentNotFound(group, name, self.names(group), "; ".join(why))

    def entry(self, group: str, name: str) -> PluginEntry:
        """The single claim of ``name`` in ``group``.

        Raises:
            ComponentNotFound: nothing is registered under ``name`` (with close matches).
            PluginConflict: two distributions claim ``name``.
        """
        self._check_group(group)
        claims = self._discover()[group].get(name)
        if not claims:
            raise self.not_found(group, name)
        if len(claims) > 1:
            raise _conflict(claims)
        return claims[0]

    def get(self, group: str, name: str) -> type:
        """Imports (once) and returns the plugin class registered as ``name`` in ``group``.

        Raises:
            ComponentNotFound, PluginConflict: see :meth:`entry`.
            PluginLoadError: the import failed or the object is not a plugin class with an ``Args`` model.
        """
        entry = self.entry(group, name)
        key = (group, name)
        if key in self._errors:
            raise PluginLoadError(self._errors[key])
        if key not in self._loaded:
            try:
                if not ENTRY_TARGET.fullmatch(entry.target):
                    raise PluginLoadError(f"its value {entry.target!r} is not of the form 'package.module:Class'")
                self._loaded[key] = _validated(entry, self._eps[entry].load())
            except (Exception, SystemExit) as exc:  # a broken plugin is a reported row, never a crash of the others
                reason = exc.args[0] if isinstance(exc, PluginLoadError) else f"{type(exc).__name__}: {exc}"
                self._errors[key] = f"cannot load plugin {entry.describe()}: {reason}"
                raise PluginLoadError(self._errors[key]) from exc
        return self._loaded[key]

    def build(self, group: str, name: str, args: BaseModel | dict | None = None, **context: Any) -> Any:
        """Builds the plugin ``name`` of ``group`` from its arguments (its ``Args``, or a mapping validated into
        them) and the pipeline context (keyword arguments of its constructor).

        Raises:
            PluginLoadError: the plugin cannot be loaded.
            PluginArgsError: the mapping does not validate into its ``Args`` (each field's problem named).
        """
        cls = self.get(group, name)
        if not isinstance(args, cls.Args):
            try:
                args = cls.Args.model_validate(args or {})
            except ValidationError as exc:
                problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or '(arguments)'}: {e['msg']}"
                                     for e in exc.errors())
                raise PluginArgsError(f"plugin {name!r} of group '{GROUP_PREFIX}{group}': its arguments do not "
                                      f"validate: {problems}") from None
        return cls(args, **context)

    def load_error(self, group: str, name: str) -> str | None:
        """Tries to load a plugin; returns the error text, or None when it loads."""
        try:
            self.get(group, name)
        except (PluginLoadError, PluginConflict) as exc:
            return str(exc)
        return None


def _conflict(claims: list[PluginEntry]) -> PluginConflict:
    first = claims[0]
    where = f"the name {first.name!r} in group '{GROUP_PREFIX}{first.group}'"
    targets = "; ".join(c.target for c in claims)
    one = {c.distribution for c in claims} == {first.distribution} and first.distribution != UNKNOWN_DISTRIBUTION
    if one:  # importlib.metadata reads one copy of a distribution: one package names the plugin twice
        return PluginConflict(
            f"{where} is registered {len(claims)} times by {first.distribution!r}, as {targets}: a package names "
            f"each of its plugins once in a group; remove the others from its entry points (the "
            f"[project.entry-points.\"{GROUP_PREFIX}{first.group}\"] table of its pyproject.toml) and install it "
            f"again.")
    dists = " and ".join(repr(c.distribution) for c in claims)
    return PluginConflict(
        f"{where} is registered by {dists}: {targets}. A plugin package registers names of its own: rename the entry "
        f"point in the package that reuses it (filterkit's own names are listed by `filterkit plugins`), or uninstall "
        f"one."
    )


#: what an entry point's value names: ``package.module:Class``, maybe with extras (``importlib.metadata``'s object
#: reference)
ENTRY_TARGET = re.compile(r"[\w.]+\s*:\s*[\w.]+(\s*\[[^\]]*\])?")


def _validated(entry: PluginEntry, obj: object) -> type:
    if not isinstance(obj, type):
        raise PluginLoadError(f"{entry.target} is not a plugin class (got a {type(obj).__name__})")
    args = getattr(obj, "Args", None)
    if not (isinstance(args, type) and issubclass(args, BaseModel)):
        raise PluginLoadError(f"{entry.target}: the class {obj.__name__} has no `Args` pydantic model (a nested "
                              f"class, e.g. deriving from filterkit.registry.PluginArgs)")
    return obj


_default: Registry | None = None


def default_registry() -> Registry:
    """The process-wide registry (created on first use)."""
    global _default
    if _default is None:
        _default = Registry()
    return _default


def get(group: str, name: str) -> type:
    """Shortcut for ``default_registry().get(group, name)``."""
    return default_registry().get(group, name)


def build(group: str, name: str, args: BaseModel | dict | None = None, **context: Any) -> Any:
    """Shortcut for ``default_registry().build(group, name, args, **context)``."""
    return default_registry().build(group, name, args, **context)
