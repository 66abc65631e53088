"""Reading recipes: YAML with line numbers, ``extends``, validation with every error at once.

A recipe may start with ``extends: <other recipe file>`` (relative to itself) and override fields. Mappings merge
key by key, except that a component (a key of :data:`COMPONENT_KEYS`) given another ``name`` replaces the parent's
component with its arguments; ``stages`` merge by stage ``name`` (a stage that the child names again is merged into
the parent's, a new name is appended, ``skip: true`` drops one, and skipping a name the parent lacks is an error);
every other list, and every scalar, is replaced.

Each value remembers the file and line it came from, so a validation error reads
``recipe.yaml:5: model.backbone.args.depth: extra inputs are not permitted``.
"""

from __future__ import annotations

import traceback
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from filterkit.errors import FilterkitError, PluginLoadError, RecipeError, RecipeIssue, close_matches
from filterkit.recipe.schema import KINDS, StageSpec, recipe_model
from filterkit.registry import Registry, default_registry

Where = tuple[Path, int]

#: Recipe keys whose value is a component, and the entry-point group it comes from.
COMPONENT_KEYS = {
    "backbone": "backbones",
    "seg_head": "seg_heads",
    "depth_head": "depth_heads",
    "pose_head": "pose_heads",
    "flow_head": "flow_heads",
    "predict": "predict_steps",
    "fusion": "fusions",
    "flow_teacher": "flow_teachers",
    "dataset": "datasets",
}


class LocatedDict(dict):
    """A mapping read from YAML; ``where[key]`` is the (file, line) of each key."""

    def __init__(self, *args: Any, where: dict[Any, Where] | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.where: dict[Any, Where] = dict(where or {})


class LocatedList(list):
    """A sequence read from YAML; ``where[i]`` is the (file, line) of each item."""

    def __init__(self, items: Any = (), where: list[Where] | None = None):
        super().__init__(items)
        self.where: list[Where] = list(where or [])


def _locate(node: yaml.Node, data: Any, loader: yaml.SafeLoader, path: Path) -> Any:
    if isinstance(node, yaml.MappingNode) and isinstance(data, dict):
        out = LocatedDict()
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            if key in data:
                out[key] = _locate(value_node, data[key], loader, path)
                out.where[key] = (path, key_node.start_mark.line + 1)
        return out
    if isinstance(node, yaml.SequenceNode) and isinstance(data, list):
        items = [_locate(n, d, loader, path) for n, d in zip(node.value, data)]
        return LocatedList(items, [(path, n.start_mark.line + 1) for n in node.value])
    return data


MERGE_TAG = "tag:yaml.org,2002:merge"


def _check_unique_keys(node: yaml.Node, loader: yaml.SafeLoader, path: Path, loc: str = "",
                       seen: set[int] | None = None) -> None:
    """That no mapping of the YAML tree gives a key twice, which YAML resolves silently to the last (a second
    ``stages:`` would drop the first). Merge keys (``<<: *anchor``), whose keys a mapping may override, are no
    duplicates; read before the tree is constructed, which rewrites the merges in place."""
    seen = set() if seen is None else seen
    if id(node) in seen:  # an alias: its node was read where it is anchored
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        lines: dict[Any, int] = {}
        for key_node, value_node in node.value:
            if key_node.tag == MERGE_TAG:  # its mappings are checked, not their keys against this one's
                _check_unique_keys(value_node, loader, path, loc, seen)
                continue
            # the key as YAML reads it: yes and true are one key, 1 and "1" two
            key = loader.construct_object(key_node) if isinstance(key_node, yaml.ScalarNode) else id(key_node)
            field = f"{loc}.{key}" if loc else str(key)
            if key in lines:
                raise RecipeError([RecipeIssue(path, key_node.start_mark.line + 1, field,
                                               f"is given twice in one mapping (first at line {lines[key]})")])
            lines[key] = key_node.start_mark.line + 1
            _check_unique_keys(value_node, loader, path, field, seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_unique_keys(item, loader, path, f"{loc}.{i}", seen)


def read_yaml(path: Path) -> Any:
    """Reads one YAML file safely (``yaml.SafeLoader``), keeping the line of every key and item.

    Raises:
        RecipeError: the file is missing, unreadable, or not valid YAML (with the line of the problem).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RecipeError([RecipeIssue(path, None, "", f"cannot read recipe: {exc.strerror or exc}")]) from exc
    except UnicodeDecodeError as exc:
        raise RecipeError([RecipeIssue(path, None, "", f"not a recipe: byte {exc.start} is not UTF-8 text "
                                                       f"({exc.reason}); a recipe is a YAML text file")]) from None
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is not None:
            _check_unique_keys(node, loader, path)
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark is not None else None
        raise RecipeError([RecipeIssue(path, line, "", f"invalid YAML: {problem}")]) from exc
    finally:
        loader.dispose()
    return _locate(node, data, loader, path) if node is not None else None


def _merge(base: Any, over: Any, key: Any = None) -> Any:
    if (key in COMPONENT_KEYS and isinstance(base, dict) and isinstance(over, dict)
            and base.get("name", over.get("name")) != over.get("name", base.get("name"))):
        return over  # another component: its arguments are not the parent component's
    if isinstance(base, dict) and isinstance(over, dict):
        out = LocatedDict(base, where=getattr(base, "where", {}))
        for k, v in over.items():
            out[k] = _merge(base[k], v, k) if k in base else v
            if k in getattr(over, "where", {}):
                out.where[k] = over.where[k]
        return out
    if key == "stages" and isinstance(base, list) and isinstance(over, list):
        return _merge_stages(base, over)
    return over


def _missing_stage_fields(stage: dict) -> list[str]:
    """The fields a stage must give that ``stage`` does not."""
    return [n for n, f in StageSpec.model_fields.items() if f.is_required() and n not in stage]


def _merge_stages(base: list, over: list) -> LocatedList:
    out = LocatedList(base, getattr(base, "where", [None] * len(base)))
    index = {s.get("name"): i for i, s in enumerate(base) if isinstance(s, dict)}
    for i, stage in enumerate(over):
        where = over.where[i] if isinstance(over, LocatedList) else None
        name = stage.get("name") if isinstance(stage, dict) else None
        if name in index:
            out[index[name]] = _merge(base[index[name]], stage)
            out.where[index[name]] = where
        elif isinstance(stage, dict) and stage.get("skip") is True:
            file, line = where or (None, None)
            raise RecipeError([RecipeIssue(file, line, f"stages.{i}.name", f"skip: no stage {name!r} in the recipe "
                                           f"this one extends (its stages: {', '.join(map(str, index))})")])
        elif isinstance(stage, dict) and _missing_stage_fields(stage) and close_matches(str(name), map(str, index)):
            file, line = where or (None, None)
            meant = " or ".join(repr(m) for m in close_matches(str(name), map(str, index)))
            raise RecipeError([RecipeIssue(file, line, f"stages.{i}.name", f"no stage {name!r} in the recipe this one "
                                           f"extends; did you mean {meant}? (its stages: "
                                           f"{', '.join(map(str, index))}; a new stage gives "
                                           f"{', '.join(_missing_stage_fields(stage))} too)")])
        else:
            out.append(stage)
            out.where.append(where)
    return out


def resolve(path: str | Path, _seen: tuple[Path, ...] = ()) -> LocatedDict:
    """Reads a recipe file and everything it ``extends``, merged (not yet validated)."""
    path = Path(path).resolve()
    if path in _seen:
        cycle = " -> ".join(str(p) for p in (*_seen, path))
        raise RecipeError([RecipeIssue(path, None, "extends", f"recipes extend each other in a cycle: {cycle}")])
    data = read_yaml(path)
    if data is None:
        data = LocatedDict()
    if not isinstance(data, dict):
        kind = "a list" if isinstance(data, list) else f"a {type(data).__name__}"
        raise RecipeError([RecipeIssue(path, 1, "", f"a recipe is a mapping of fields (model:, data:, stages:...), "
                                                    f"got {kind}")])
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise RecipeError([RecipeIssue(path, data.where.get("extends", (path, None))[1], "extends",
                                       "expected the path of another recipe file")])
    if not (path.parent / parent).is_file():
        raise RecipeError([RecipeIssue(path, data.where.get("extends", (path, None))[1], "extends",
                                       f"{parent!r}: no recipe file at {path.parent / parent} (relative to the "
                                       "folder of the recipe that extends it)")])
    return _merge(resolve(path.parent / parent, (*_seen, path)), data)


def _plain(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _plain(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_plain(v) for v in data]
    return data


def _drop_skipped(data: LocatedDict) -> LocatedDict:
    stages = data.get("stages")
    if isinstance(stages, list):
        kept = [i for i, s in enumerate(stages) if not (isinstance(s, dict) and s.get("skip") is True)]
        where = getattr(stages, "where", [None] * len(stages))
        data["stages"] = LocatedList([stages[i] for i in kept], [where[i] for i in kept])
    return data


def _step(node: Any, part: Any, where: tuple) -> tuple[Any, tuple]:
    """The value at key or index ``part`` of ``node`` and its (file, line), else None and ``where``."""
    if isinstance(node, dict) and part in node:
        return node[part], getattr(node, "where", {}).get(part) or where
    if isinstance(node, list) and isinstance(part, int) and part < len(node):
        item_where = getattr(node, "where", [])
        return node[part], (item_where[part] if part < len(item_where) else None) or where
    return None, where


def value_location(path: str | Path, loc: str) -> tuple[Path | None, int | None]:
    """The file and line of the value at the dotted field path ``loc`` (``stages.1.trainable``) of the recipe at
    ``path``, after ``extends`` and skipped stages; the nearest enclosing value's where the field is not written."""
    try:
        node = _drop_skipped(resolve(path))
    except RecipeError:
        return None, None
    where: tuple = (None, None)
    for part in loc.split("."):
        node, where = _step(node, int(part) if part.isdigit() else part, where)
    return where


def _issue(error: dict, data: Any, default_file: Path, registry: Registry) -> RecipeIssue:
    """Turns one pydantic error into a located issue, dropping union tags from the path."""
    node, where, loc = data, (default_file, None), []
    parent_key = None
    for part in error["loc"]:
        if isinstance(node, dict) and part not in node and node.get("name") == part:
            continue  # the discriminated union's tag, not a key of the recipe
        loc.append(str(part))
        node, where = _step(node, part, where)
        parent_key = part if isinstance(part, str) else parent_key
    if error["type"] == "union_tag_invalid" and isinstance(node, dict) and "name" in node:
        loc.append("name")  # the offending value is the component's name
        where = getattr(node, "where", {}).get("name") or where
    return RecipeIssue(where[0], where[1], ".".join(loc), _message(error, parent_key, registry))


def _message(error: dict, key: Any, registry: Registry) -> str:
    group = COMPONENT_KEYS.get(key)
    if error["type"] == "union_tag_invalid" and group:
        return registry.not_found(group, error["ctx"]["tag"]).describe(KINDS[group])
    if error["type"] == "union_tag_not_found" and group:
        return f"a {KINDS[group]} needs a `name`; registered: {', '.join(registry.names(group)) or '(none)'}"
    msg = error["msg"].removeprefix("Value error, ")
    if error["type"] == "literal_error":
        msg += f" (got {error['input']!r})"
    return msg[:1].lower() + msg[1:]


def named_components(data: Any) -> frozenset[tuple[str, str]]:
    """The ``(group, name)`` of every component that recipe data names: each mapping with a ``name`` under a key of
    :data:`COMPONENT_KEYS` (a list under such a key, as ``predict``, holds one per item)."""
    found: set[tuple[str, str]] = set()

    def walk(node: Any, key: Any) -> None:
        if isinstance(node, dict):
            if key in COMPONENT_KEYS and isinstance(node.get("name"), str):
                found.add((COMPONENT_KEYS[key], node["name"]))
            for k, v in node.items():
                walk(v, k)
        elif isinstance(node, list):
            for item in node:
                walk(item, key)

    walk(data, None)
    return frozenset(found)


def load_recipe(path: str | Path, registry: Registry | None = None) -> BaseModel:
    """Reads, merges and validates a recipe; nothing is built.

    Raises:
        RecipeError: every problem at once, each with its file, line and field path.
    """
    registry = registry or default_registry()
    path = Path(path)
    data = _drop_skipped(resolve(path))
    return validate_recipe(data, path.resolve(), registry)


def validate_recipe(data: Any, source: Path, registry: Registry | None = None) -> BaseModel:
    """Validates resolved recipe data (after ``extends``), e.g. the recipe stored in a checkpoint.

    Args:
        data: the recipe, plain or with the lines of its values (:func:`resolve`).
        source: the file the issues of values without a line are put in.

    Raises:
        RecipeError: every problem at once, each with its field path (and line, where ``data`` has it).
        PluginLoadError: a plugin's own validator raised something else than pydantic turns into a problem of the
            field (a ``KeyError``: a defect of the plugin, whose validators raise ``ValueError``), with its module.
    """
    registry = registry or default_registry()
    plain = _plain(data)
    try:
        return recipe_model(registry, named_components(plain)).model_validate(plain)
    except ValidationError as exc:
        raise RecipeError([_issue(e, data, source, registry) for e in exc.errors()]) from None
    except FilterkitError:
        raise
    except Exception as exc:
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        raise PluginLoadError(f"{source}: validating the recipe raised {type(exc).__name__}: {exc}, in "
                              f"{frame.filename}:{frame.lineno} ({frame.name}); a plugin's validator says a wrong "
                              "argument with a ValueError") from exc


def dump_recipe(recipe: BaseModel) -> str:
    """The fully resolved recipe (after ``extends``, with defaults) as YAML."""
    return yaml.safe_dump(recipe.model_dump(mode="json"), sort_keys=False)
