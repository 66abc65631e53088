"""``filterkit eval``: run trained filters online over each evaluation sequence of a split, score them with the
meters of :mod:`filterkit.metrics`, and write ``results.json``, ``results.md`` and picture panels.

The recipe gives the data (its ``data`` section) and the protocol (its ``eval`` section: split, the frames of one
evaluation sequence, the TC flow teacher and options, how many sequences and panels). Each checkpoint's model is
rebuilt from the recipe stored in the checkpoint, so models of different recipes (the per-frame baseline, the
ablations, MCDS-VSS) are compared on exactly the same sequences, flows and references.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from pydantic import BaseModel
from torch.utils.data import Dataset
from tqdm import tqdm

from filterkit.api import load_model, untrained_modules
from filterkit.data.sample import collate_clips
from filterkit.environment import environment
from filterkit.errors import ComponentNotFound, DataError, FilterkitError, RecipeError
from filterkit.eval.flows import (
    ground_truth_teachers,
    has_flow_ground_truth,
    sequence_flows,
    tc_sequence_names,
    tc_teacher,
)
from filterkit.eval.meters import ModelMeters, PanelFrame, References
from filterkit.eval.report import add_shared_class_tc, summary, write_results
from filterkit.metrics import layout_prior
from filterkit.outputs import output_folder, write_png_atomic
from filterkit.recipe import load_recipe
from filterkit.train.data import build_dataset, check_frame_size, evenly_spaced
from filterkit.train.distributed import pick_device
from filterkit.viz import comparison_panel, stage_panel

#: Training frames whose ground-truth depth makes the layout prior (evenly spaced over the training split).
LAYOUT_PRIOR_FRAMES = 64


def model_names(checkpoints: list[Path]) -> list[str]:
    """A short unique name per checkpoint: the run folder of ``<run>/<stage>/final.pt``, else the file's stem; where
    two stages of one run are compared, ``<run>-<stage>``; where still two agree, numbered."""
    def run(p: Path) -> str:
        return p.parent.parent.name if p.name == "final.pt" and p.parent.parent.name else p.stem

    names = [run(p) for p in checkpoints]
    names = [f"{n}-{p.parent.name}" if names.count(n) > 1 and p.name == "final.pt" else n
             for n, p in zip(names, checkpoints)]
    return [f"{n} ({i + 1})" if names.count(n) > 1 else n for i, n in enumerate(names)]


def _file_part(name: str) -> str:
    """``name`` as part of a file name: letters, digits, ``.``, ``-`` and ``_``; anything else ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "model"


def training_layout_prior(recipe: BaseModel, frames: int = LAYOUT_PRIOR_FRAMES) -> torch.Tensor | None:
    """The per-pixel median ground-truth depth of ``frames`` training frames, or None when they have no depth."""
    dataset = build_dataset(recipe.data, recipe.data.train_split, [0], recipe.seed, augment=False)
    depths = []
    for i in evenly_spaced(len(dataset), frames):
        clip = dataset[i]
        if clip.depth is None:
            return None
        depths.append(clip.depth[0])
    return layout_prior(torch.stack(depths))


def _write_panels(out: Path, name: str, panels: dict[str, PanelFrame]) -> None:
    """The stage panel of every model, and each filter beside the first per-frame (memoryless) model."""
    folder = out / "panels"
    folder.mkdir(parents=True, exist_ok=True)
    name = _file_part(name)
    for label, p in panels.items():
        write_png_atomic(folder / f"{name}_{_file_part(label)}_stages.png",
                         stage_panel(p.image, p.seg_ego, p.seg_object, p.labels, p.update_gate))
    per_frame = next((label for label, p in panels.items() if p.memoryless), None)
    for label, p in panels.items():
        if per_frame is not None and label != per_frame:
            panel = comparison_panel(p.image, panels[per_frame].labels, p.labels, p.depth, p.residual_flow,
                                     p.update_gate, filter_name=label)
            write_png_atomic(folder / f"{name}_{_file_part(label)}_vs_{_file_part(per_frame)}.png", panel)


def evaluation_sequences(recipe: BaseModel, split: str | None = None) -> Dataset:
    """The evaluation's sequences: ``eval.frames`` on ``split`` (default ``eval.split``), at least one.

    Raises:
        DataError: the split cannot be built or holds no sequence of the evaluation frames (a video shorter than
            ``eval.frames``).
    """
    frames, split = recipe.eval.frames, split or recipe.eval.split
    try:
        dataset = build_dataset(recipe.data, split, frames, recipe.seed, augment=False)
    except DataError as exc:
        raise DataError(f"the evaluation's sequences (eval.frames {frames} on split {split!r}): {exc}") from exc
    if len(dataset) == 0:
        raise DataError(f"split {split!r} has no sequence of the evaluation frames {frames}")
    return dataset


def evaluate(recipe: BaseModel | str | Path, checkpoints: list[Path], *, split: str | None = None,
             out: Path | None = None, names: list[str] | None = None, device: str | None = None,
             max_sequences: int | None = None, layout_frames: int = LAYOUT_PRIOR_FRAMES, progress: bool = True,
             recipes: list[BaseModel | None] | None = None,
             log: Callable[[str], None] = print) -> dict[str, Any]:
    """Evaluates checkpoints on the evaluation sequences of a split, all on the same sequences and flows.

    Args:
        recipe: the recipe (or its path) whose ``data`` and ``eval`` sections say what to evaluate on and how.
        checkpoints: checkpoints written by ``filterkit train``; each model is rebuilt from its stored recipe.
        split: the split (default the recipe's ``eval.split``).
        out: output folder (default ``<recipe output.dir>/eval``).
        names: a name per checkpoint for the tables (default :func:`model_names`).
        device: ``auto`` | ``cpu`` | ``cuda`` (default the recipe's ``device``).
        max_sequences: evaluate at most this many sequences (default the recipe's ``eval.max_sequences``).
        layout_frames: training frames of the layout prior, evenly spaced over the training split (reading them
            is the slow part of a small evaluation when the data are rendered on the fly).
        progress: show a progress bar.
        recipes: per checkpoint, None (rebuild its own recipe's model) or a recipe whose model is built and given the
            modules the checkpoint has trained (:func:`filterkit.api.load_model`).
        log: where one-line notes go.

    Returns:
        The results as written to ``out/results.json``: ``split``, ``sequences``, ``frames``, ``protocol``,
        ``models`` (name -> ``checkpoint``, ``stage``, ``recipe_hash``, ``segmentation``,
        ``temporal_consistency``, and where measured ``depth``, ``ego_motion``, ``residual_flow`` |
        ``optical_flow``, and ``summary``: the values of :data:`~filterkit.eval.report.SUMMARY_COLUMNS`), and
        ``references`` (the trivial predictors' scores, a zero residual flow per model with a residual flow).

    Raises:
        DataError: the split has no sequence with the evaluation frames.
        CheckpointError: a checkpoint cannot be loaded.
        RecipeError: the evaluation protocol is inconsistent (e.g. TC with the residual-flow teacher).
    """
    recipe_path = recipe if isinstance(recipe, str | Path) else None
    recipe = load_recipe(recipe) if recipe_path is not None else recipe
    spec, split = recipe.eval, split or recipe.eval.split
    out = output_folder(out if out is not None else Path(recipe.output.dir) / "eval", "--out", create=False)
    checkpoints = [Path(c) for c in checkpoints]
    names = names or model_names(checkpoints)
    if len(names) != len(checkpoints) or len({_file_part(n) for n in names}) != len(names):
        raise FilterkitError(f"--names: expected {len(checkpoints)} distinct names, one per checkpoint, that stay "
                             f"distinct in file names (letters, digits, '.', '-', '_'), got {names}")
    recipes = recipes or [None] * len(checkpoints)
    if len(recipes) != len(checkpoints):
        raise FilterkitError(f"model recipes: expected one per checkpoint ({len(checkpoints)}), got {len(recipes)}")
    dev = pick_device(device or recipe.device)
    models = [load_model(c, dev, r) for c, r in zip(checkpoints, recipes)]
    for checkpoint, own, (model, _, payload) in zip(checkpoints, recipes, models):
        untrained = untrained_modules(model, payload) if own is None else []
        if untrained:
            log(f"eval: {checkpoint}: no stage up to {payload['stage']!r} trained the filter's "
                f"{', '.join(untrained)}, which are evaluated as initialised (--model-recipes gives the recipe of "
                "the model it is, e.g. the per-frame one)")
    dataset = evaluation_sequences(recipe, split)
    count = min(len(dataset), max_sequences or spec.max_sequences or len(dataset))
    tc_options = {"occlusion_mask": spec.tc_occlusion_mask, "etc_compatible": spec.etc_compatible}
    tc_names = tc_sequence_names(spec.tc_sequences) if spec.tc_sequences is not None else None
    depth_range = spec.depth_range or (recipe.model.min_depth, recipe.model.max_depth)  # one for every row
    meters = {name: ModelMeters(r.model.num_classes, *depth_range, tc_options)
              for name, (_, r, _) in zip(names, models)}
    first = dataset[0]
    for model, _, _ in models:
        check_frame_size(first, model.stride)
    first = collate_clips([first])
    if first.label_mask[0].nonzero().flatten().tolist() == [0]:
        log(f"eval: the labelled frame is the first of its sequence (eval.frames {spec.frames}), where a filter has "
            "no history yet, so mIoU scores no filtering: give eval.frames offsets before the labelled one")
    try:
        teacher, teacher_name = tc_teacher(spec.flow_teacher, first, spec.tc_occlusion_mask)
    except RecipeError as exc:
        raise exc.located(recipe_path) from None
    teacher = teacher.to(dev)
    ground_truth = None
    if has_flow_ground_truth(first):
        try:
            ground_truth = ground_truth_teachers()
        except ComponentNotFound:
            log("eval: no 'ground_truth' flow teacher is registered; the residual flow is not scored")
    prior = training_layout_prior(recipe, layout_frames) if first.depth is not None else None
    references = References(prior, *depth_range)
    out = output_folder(out, "--out")  # once the arguments, models and data are known to evaluate
    frames, tc_scored = 0, []
    for i in tqdm(range(count), desc=f"eval {split}", unit="sequence", disable=not progress):
        clip = (first if i == 0 else collate_clips([dataset[i]])).to(dev)
        scores_tc = tc_names is None or clip.sequence[0] in tc_names
        tc_scored += [clip.sequence[0]] if scores_tc else []
        flows = sequence_flows(clip, teacher if scores_tc else None,
                               both_directions=meters[names[0]].tc.needs_flow_prev_to_cur, ground_truth=ground_truth)
        references.update(clip)
        T = clip.images.shape[1]
        panel_at = T - 1 if i < spec.panels else None
        panels = {name: meters[name].run_sequence(model, clip, flows, panel_at)
                  for name, (model, _, _) in zip(names, models)}
        if panel_at is not None:
            _write_panels(out, f"{clip.sequence[0]}_{int(clip.frame_ids[0, panel_at]):06d}", panels)
        frames += T
    if tc_names is not None and tc_names - set(tc_scored):
        unmet = sorted(tc_names - set(tc_scored))
        log(f"eval: {len(unmet)} of the {len(tc_names)} sequences of eval.tc_sequences ({spec.tc_sequences}) are not "
            f"among the {count} evaluated, so TC is scored on {len(tc_scored)}: {', '.join(unmet[:5])}"
            + (", ..." if len(unmet) > 5 else ""))
    results: dict[str, Any] = {
        "split": split, "sequences": count, "frames": frames,
        "protocol": {"frames": list(spec.frames), "tc_flow": teacher_name, "tc_sequences": len(tc_scored),
                     "tc_occlusion_mask": spec.tc_occlusion_mask, "etc_compatible": spec.etc_compatible},
        "models": {}, "references": references.results(), "machine": environment(),
    }
    for name, checkpoint, (_, _, payload) in zip(names, checkpoints, models):
        results["models"][name] = {"checkpoint": str(checkpoint), "stage": payload.get("stage"),
                                   "recipe_hash": payload.get("recipe_hash"), **meters[name].results()}
    for name, scores in results["models"].items():
        if "residual_flow" in scores:
            results["references"][f"zero residual flow ({name})"] = {"residual_flow": scores["residual_flow"]["zero"]}
    add_shared_class_tc(results["models"])
    for scores in results["models"].values():
        scores["summary"] = summary(scores)
    json_path, md_path = write_results(results, out)
    log(f"eval: wrote {json_path} and {md_path}")
    return results


def main(args: argparse.Namespace) -> int:
    """``filterkit eval``: prints the main table."""
    from filterkit.eval.report import markdown_table

    recipes = [None if r == "-" else load_recipe(r) for r in args.model_recipes] if args.model_recipes else None
    results = evaluate(args.recipe, [args.checkpoint, *args.compare], split=args.split, out=args.out,
                       names=args.names, device=args.device, max_sequences=args.max_sequences, recipes=recipes)
    print(markdown_table(results))
    return 0
