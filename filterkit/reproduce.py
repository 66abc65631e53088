"""The main job: the paper's claim on the synthetic scenes, end to end, on a CPU (``filterkit reproduce``).

It trains MCDS-VSS's four stages (``recipes/synthetic/mcds_vss.yaml``), evaluates the per-frame model (the stage-1
model without a filter: the paper's "ResNet18 + SSL" row) beside the trained filter on held-out sequences, and
writes the comparison table, the pictures and the loss curves. With ``--ablations`` it also trains the filter-design
ablations (``convgru``, ``flow_only``, ``geom_only``) from the same stage-1 model, as the paper's filter-design
table does. A killed run continues where it stopped when run again.

Outputs under ``OUT``: ``results.md`` and ``results.json`` (one object per model with the table's columns, plus
the wall time of each stage, and what the run ran on: ``machine``, :func:`filterkit.environment.environment`),
``eval/`` (the evaluation's own results and the panels), ``loss_curves.png``, and one training folder per recipe.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from pydantic import BaseModel

import filterkit_recipes
from filterkit.environment import describe
from filterkit.eval.report import SUMMARY_COLUMNS, markdown_table
from filterkit.outputs import output_folder, write_text_atomic
from filterkit.recipe import load_recipe
from filterkit.viz.curves import plot_loss_curves

#: The synthetic recipes as installed (the repository's ``recipes/synthetic``, package ``filterkit_recipes``).
RECIPES = Path(filterkit_recipes.__file__).parent / "synthetic"
FILTER = "mcds_vss"
ABLATIONS = ("convgru", "flow_only", "geom_only")
NAMES = {"per_frame": "per-frame", "mcds_vss": "MCDS-VSS", "convgru": "ConvGRU", "flow_only": "flow-only",
         "geom_only": "geom-only"}


def _train_stages(name: str, recipe: BaseModel, recipe_path: Path, out: Path, init: Path | None, log
                  ) -> tuple[Path, dict[str, float]]:
    """Trains the stages of one recipe (all of them, or those after stage 1 when ``init`` gives stage 1's weights).

    Returns the final checkpoint and the wall time of each stage in seconds: the training time the stage recorded
    (``wall_s`` of its ``summary.json``, the same whether this run or an earlier one trained it), or, where it
    recorded none, the time this call took for it.
    """
    from filterkit.train.engine import train

    stages = recipe.stages[1:] if init is not None else recipe.stages
    times: dict[str, float] = {}
    final = None
    for stage in stages:
        start = time.perf_counter()
        result = train(recipe, recipe_path, stage=stage.name, resume=True, output=out / name,
                       init=init if stage is stages[0] else None)
        summary = result["stages"][stage.name]
        earlier = summary.get("resumed_complete", False)
        times[stage.name] = round(summary.get("wall_s", time.perf_counter() - start), 1)
        final = Path(result["final_checkpoint"])
        log(f"reproduce: {NAMES[name]} stage {stage.name!r} took {times[stage.name]:.0f} s"
            + (" (in an earlier run)" if earlier else ""))
    return final, times


def reproduce(out: Path, *, ablations: bool = False, recipes: Path = RECIPES, log=print) -> dict[str, Any]:
    """Runs the main job and writes its outputs under ``out``; returns what ``results.json`` holds."""
    from filterkit.eval.run import evaluate

    paths = {n: recipes / f"{n}.yaml" for n in (FILTER, "per_frame", *(ABLATIONS if ablations else ()))}
    loaded = {n: load_recipe(p) for n, p in paths.items()}  # every recipe checked before the first step
    out = output_folder(out, "--out")
    started = time.perf_counter()
    filter_final, filter_times = _train_stages(FILTER, loaded[FILTER], paths[FILTER], out, None, log)
    stage1 = out / FILTER / loaded[FILTER].stages[0].name / "final.pt"
    checkpoints = {"per_frame": stage1, FILTER: filter_final}
    wall_times = {"per_frame": {}, FILTER: filter_times}
    for name in ABLATIONS if ablations else ():
        checkpoints[name], wall_times[name] = _train_stages(name, loaded[name], paths[name], out, stage1, log)

    start = time.perf_counter()
    results = evaluate(paths[FILTER], list(checkpoints.values()), out=out / "eval",
                       names=[NAMES[n] for n in checkpoints], recipes=[loaded[n] for n in checkpoints])
    eval_time = round(time.perf_counter() - start, 1)
    plot_loss_curves({NAMES[n]: out / n / "metrics.jsonl" for n in checkpoints if n != "per_frame"},
                     out / "loss_curves.png")

    summary = {
        "models": {NAMES[n]: {**results["models"][NAMES[n]]["summary"], "stage_wall_time_s": wall_times[n]}
                   for n in checkpoints},
        "references": results.get("references", {}),
        "warnings": stage1_warnings(results),
        "wall_time_s": {"total": round(time.perf_counter() - started, 1), "evaluation": eval_time},
        "machine": results["machine"],
        "split": results["split"], "sequences": results["sequences"], "frames": results["frames"],
    }
    write_text_atomic(out / "results.json", json.dumps(summary, indent=2))
    table = markdown_table(results)
    write_text_atomic(out / "results.md", _report(table, summary, loaded[FILTER].data.dataset.name))
    log(table)
    for warning in summary["warnings"]:
        log(f"reproduce: warning: {warning}")
    log(f"reproduce: total {summary['wall_time_s']['total']:.0f} s; wrote {out / 'results.md'}, "
        f"{out / 'results.json'}, {out / 'loss_curves.png'}, panels in {out / 'eval' / 'panels'}")
    return summary


def stage1_warnings(results: dict[str, Any]) -> list[str]:
    """A warning when stage 1 failed: the per-frame model's depth (stage 1's) no better than the layout prior's.

    Whether self-supervised depth and pose lock in depends on the seed and on the path of the run (docs/results.md,
    "How reliably stage 1 locks in"); a stage 1 that did not leaves a depth worse than the training set's median
    map, and every later stage inherits it.

    Returns:
        The messages: none where stage 1 learned depth or where the data have no depth.
    """
    depth = results["models"][NAMES["per_frame"]]["summary"]["depth abs-rel"]
    prior = results.get("references", {}).get("layout prior", {}).get("depth", {}).get("abs_rel")
    if depth is None or prior is None or depth < prior:
        return []
    return [f"stage 1 did not learn depth: the per-frame model's depth abs-rel {depth:.3f} is no better than the "
            f"layout prior's {prior:.3f}, so its depth and ego-motion did not lock in (docs/results.md, \"How "
            f"reliably stage 1 locks in\"); train again with another seed"]


def _report(table: str, summary: dict[str, Any], dataset: str) -> str:
    times = "\n".join(f"* {name}: " + ", ".join(f"{stage} {s:.0f} s" for stage, s in model["stage_wall_time_s"].items())
                      for name, model in summary["models"].items() if model["stage_wall_time_s"])
    return (f"# MCDS-VSS on the {dataset} data\n\n{table}\n\n"
            f"Columns: {', '.join(SUMMARY_COLUMNS)}; mIoU and the TCs in percent on the {summary['split']} split "
            f"({summary['sequences']} sequences, {summary['frames']} frames). Rows in italics are reference "
            f"predictors.\n\nWall time per stage:\n{times}\n* evaluation: {summary['wall_time_s']['evaluation']:.0f} s"
            f"\n* total: {summary['wall_time_s']['total']:.0f} s on {describe(summary['machine'])}\n"
            + "".join(f"\n**Warning:** {warning}\n" for warning in summary["warnings"]))
