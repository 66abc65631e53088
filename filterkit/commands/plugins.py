"""``filterkit plugins``: every group, every registered name, its distribution, broken entry points, and entry points
in a ``filterkit.*`` group that does not exist."""

from __future__ import annotations

import difflib
import json

from filterkit.outputs import plugin_prints_to_stderr
from filterkit.registry import GROUP_PREFIX, GROUPS, Registry, default_registry


def interfaces() -> dict[str, type]:
    """The interface each group's plugins implement (docs/plugins.md); a dataset is any map-style dataset."""
    from filterkit.filter.fuse import Fusion  # torch: only when the plugins are loaded
    from filterkit.filter.interfaces import (
        DepthHead,
        FlowHead,
        FlowTeacher,
        ImageEncoder,
        PoseHead,
        SegmentationHead,
    )
    from filterkit.filter.predict import PredictStep

    return {"backbones": ImageEncoder, "seg_heads": SegmentationHead, "depth_heads": DepthHead,
            "pose_heads": PoseHead, "flow_heads": FlowHead, "predict_steps": PredictStep, "fusions": Fusion,
            "flow_teachers": FlowTeacher}


def load_error(registry: Registry, group: str, name: str, interface: type | None) -> str | None:
    """Why a plugin cannot be used: it does not load, or its class does not implement its group's interface."""
    error = registry.load_error(group, name)
    if error is None and interface is not None and not issubclass(cls := registry.get(group, name), interface):
        error = (f"{cls.__module__}.{cls.__name__} is not a {interface.__module__}.{interface.__name__}, the "
                 f"interface of the group '{GROUP_PREFIX}{group}'")
    return error


def plugin_table(registry: Registry, load: bool = True) -> dict:
    """Every group (also an empty one) with its entries; with ``load``, each plugin is imported to report breakage
    (an import that fails, or a class that does not implement its group's interface)."""
    groups, implemented = {}, interfaces() if load else {}
    for group in GROUPS:
        rows = []
        for entry in registry.entries(group):
            error = load_error(registry, group, entry.name, implemented.get(group)) if load else None
            rows.append({
                "name": entry.name,
                "distribution": entry.distribution,
                "target": entry.target,
                "status": "unchecked" if not load else ("broken" if error else "ok"),
                "error": error,
            })
        groups[GROUP_PREFIX + group] = rows
    unknown = {group: [{"name": e.name, "distribution": e.distribution, "target": e.target} for e in entries]
               for group, entries in registry.unknown_groups().items()}
    return {
        "autoload": registry.autoload,
        "groups": groups,
        "conflicts": [str(c) for c in registry.conflicts()],
        "unknown_groups": unknown,
    }


def _unknown_group_line(group: str, rows: list[dict]) -> str:
    close = difflib.get_close_matches(group, [GROUP_PREFIX + g for g in GROUPS], n=1)
    hint = f" (did you mean {close[0]}?)" if close else f" (the groups: {', '.join(GROUP_PREFIX + g for g in GROUPS)})"
    names = ", ".join(f"{r['name']} ({r['distribution']})" for r in rows)
    return f"UNKNOWN GROUP: {group}{hint}: {names} will never be found"


def run_plugins(as_json: bool = False, load: bool = True, registry: Registry | None = None) -> int:
    """Prints the plugin table; exit status 1 when a plugin is broken, two distributions claim one name, or an entry
    point is in a group that does not exist. With ``as_json`` what the plugins print while they are imported goes to
    stderr, so that stdout is the JSON alone."""
    with plugin_prints_to_stderr(as_json):
        table = plugin_table(registry or default_registry(), load=load)
    if as_json:
        print(json.dumps(table, indent=2))
    else:
        if not table["autoload"]:
            print("third-party plugins disabled (FILTERKIT_DISABLE_PLUGIN_AUTOLOAD=1)")
        for group, rows in table["groups"].items():
            print(group)
            if not rows:
                print("  (none)")
            width = max((len(r["name"]) for r in rows), default=0)
            for r in rows:
                state = f"  BROKEN: {r['error']}" if r["status"] == "broken" else ""
                print(f"  {r['name']:<{width}}  {r['distribution']}  {r['target']}{state}")
        for conflict in table["conflicts"]:
            print(f"CONFLICT: {conflict}")
        for group, rows in table["unknown_groups"].items():
            print(_unknown_group_line(group, rows))
    broken = any(r["status"] == "broken" for rows in table["groups"].values() for r in rows)
    return 1 if broken or table["conflicts"] or table["unknown_groups"] else 0
