"""The results of ``filterkit eval``: ``results.json`` and the Markdown tables, one row per model.

The main table has the columns of :data:`SUMMARY_COLUMNS` (mIoU and the TCs in percent, the other measures in
their units), with reference rows for the trivial predictors where ground truth exists; a second table gives
per-class IoU and TC, like the paper's table of per-class results.

TC is a mean over the classes a model predicts somewhere; a class it never predicts has no TC and leaves the mean.
So a model that stops predicting a rare class it would predict inconsistently (TC near 0) gains TC without becoming
more consistent anywhere. ``shared-class TC`` is the mean over the classes that every compared model scores, which
compares models on the same classes (:func:`add_shared_class_tc`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from filterkit.data.labels import CLASS_NAMES
from filterkit.outputs import write_text_atomic

#: Columns of the main table and keys of each model's ``summary`` in ``results.json`` (fractions, metres, degrees,
#: pixels: the table shows mIoU and the two TCs in percent).
SUMMARY_COLUMNS = ("mIoU", "TC", "shared-class TC", "depth abs-rel", "delta<1.25", "pose t-err", "pose r-err",
                   "residual EPE (moving)")

_SOURCES = {
    "mIoU": ("segmentation", "miou"),
    "TC": ("temporal_consistency", "tc"),
    "shared-class TC": ("temporal_consistency", "tc_shared_classes"),
    "depth abs-rel": ("depth", "abs_rel"),
    "delta<1.25": ("depth", "delta1"),
    "pose t-err": ("ego_motion", "t_err"),
    "pose r-err": ("ego_motion", "r_err"),
    "residual EPE (moving)": ("residual_flow", "epe_moving"),
}
_PERCENT = {"mIoU", "TC", "shared-class TC"}


def class_name(index: int) -> str:
    """The Cityscapes name of a train id (``class_<i>`` beyond the 19)."""
    return CLASS_NAMES[index] if index < len(CLASS_NAMES) else f"class_{index}"


def summary(result: dict[str, Any]) -> dict[str, float | None]:
    """One model's (or reference's) values of :data:`SUMMARY_COLUMNS`; None where it was not measured."""
    row = {}
    for column, (section, key) in _SOURCES.items():
        value = result.get(section, {}).get(key)
        row[column] = None if value is None or (isinstance(value, float) and math.isnan(value)) else float(value)
    return row


def _scored(models: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {name: m for name, m in models.items() if "tc_per_class" in m.get("temporal_consistency", {})}


def shared_classes(models: dict[str, dict[str, Any]], min_iou: float | None = None) -> list[str]:
    """The classes that every model with TC scores (and, with ``min_iou``, segments with at least that IoU).

    Args:
        models: results of each model, with ``temporal_consistency.tc_per_class`` (class -> TC or None) where TC
            was measured; models without it are left out of the comparison.
        min_iou: also leave out the classes whose ``segmentation.iou`` is below this for some model: TC of a class
            a model does not segment measures only how its stray pixels of that class move.

    Example:
        >>> models = {"a": {"temporal_consistency": {"tc_per_class": {"road": 0.9, "bicycle": 0.0, "sky": 0.8}},
        ...                 "segmentation": {"iou": {"road": 0.9, "bicycle": 0.0, "sky": 0.02}}},
        ...           "b": {"temporal_consistency": {"tc_per_class": {"road": 0.7, "bicycle": None, "sky": 0.9}},
        ...                 "segmentation": {"iou": {"road": 0.8, "bicycle": 0.0, "sky": 0.5}}}}
        >>> shared_classes(models), shared_classes(models, min_iou=0.05)
        (['road', 'sky'], ['road'])
    """
    scored = list(_scored(models).values())

    def shared(c: str) -> bool:
        return all(m["temporal_consistency"]["tc_per_class"].get(c) is not None
                   and (min_iou is None or (m.get("segmentation", {}).get("iou", {}).get(c) or 0.0) >= min_iou)
                   for m in scored)

    return [c for c in (scored[0]["temporal_consistency"]["tc_per_class"] if scored else {}) if shared(c)]


def shared_class_tc(models: dict[str, dict[str, Any]], min_iou: float | None = None) -> dict[str, float | None]:
    """Each model's mean TC over :func:`shared_classes` (None where no class is shared).

    Example:
        >>> models = {"a": {"temporal_consistency": {"tc_per_class": {"road": 0.9, "bicycle": 0.0, "sky": 0.8}}},
        ...           "b": {"temporal_consistency": {"tc_per_class": {"road": 0.7, "bicycle": None, "sky": 0.9}}}}
        >>> {name: round(tc, 3) for name, tc in shared_class_tc(models).items()}
        {'a': 0.85, 'b': 0.8}
    """
    classes = shared_classes(models, min_iou)
    return {name: sum(m["temporal_consistency"]["tc_per_class"][c] for c in classes) / len(classes) if classes
            else None for name, m in _scored(models).items()}


def add_shared_class_tc(models: dict[str, dict[str, Any]]) -> None:
    """Sets ``temporal_consistency.tc_shared_classes`` of every model that has TC (:func:`shared_class_tc`)."""
    for name, tc in shared_class_tc(models).items():
        models[name]["temporal_consistency"]["tc_shared_classes"] = tc


def _cell(column: str, value: float | None) -> str:
    if value is None:
        return "–"
    if column in _PERCENT:
        return f"{100 * value:.1f}"
    return f"{value:.3f}" if column != "pose r-err" else f"{value:.2f}"


def markdown_table(results: dict[str, Any]) -> str:
    """The main table: models, then the references of the measures with ground truth."""
    header = ["model", *(f"{c} (%)" if c in _PERCENT else c for c in SUMMARY_COLUMNS)]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" + " ---: |" * len(SUMMARY_COLUMNS)]
    rows = [(name, model["summary"]) for name, model in results["models"].items()]
    rows += [(f"*{name}*", summary(ref)) for name, ref in results.get("references", {}).items()]
    for name, row in rows:
        lines.append("| " + " | ".join([name, *(_cell(c, row[c]) for c in SUMMARY_COLUMNS)]) + " |")
    return "\n".join(lines)


def per_class(values: list[float | None]) -> dict[str, float | None]:
    """A meter's per-class list keyed by class name, in train-id order."""
    return {class_name(i): v for i, v in enumerate(values)}


def per_class_table(results: dict[str, Any]) -> str:
    """IoU and TC per class (percent) of every model, for the classes that occur."""
    models = results["models"]
    columns = [(m["segmentation"]["iou"], m.get("temporal_consistency", {}).get("tc_per_class", {}))
               for m in models.values()]
    names = list(next(iter(columns))[0]) if columns else []
    header = ["class"] + [f"{name} {what}" for name in models for what in ("IoU", "TC")]
    lines = ["| " + " | ".join(header) + " |", "| --- |" + " ---: |" * (len(header) - 1)]
    for c in names:
        if all(iou.get(c) is None and tc.get(c) is None for iou, tc in columns):
            continue
        cells = [c] + [cell for iou, tc in columns for cell in (_cell("mIoU", iou.get(c)), _cell("TC", tc.get(c)))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_results(results: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """Writes ``out/results.json`` (NaN and infinity as null) and ``out/results.md`` (both tables), atomically.

    Returns:
        The two paths.
    """
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / "results.json", out / "results.md"
    write_text_atomic(json_path, json.dumps(_json_safe(results), indent=2) + "\n")
    protocol = results["protocol"]
    tc_on = protocol["tc_sequences"]
    write_text_atomic(
        md_path,
        f"# Evaluation on split `{results['split']}`\n\n"
        f"{results['sequences']} sequences, {results['frames']} frames; TC flow: {protocol['tc_flow']}"
        f"{', occlusion mask' if protocol['tc_occlusion_mask'] else ''}"
        f"{', ETC-compatible' if protocol['etc_compatible'] else ''}"
        f"{'' if tc_on == results['sequences'] else f', TC on {tc_on} of them'}.\n\n"
        f"{markdown_table(results)}\n\n## Per class\n\n{per_class_table(results)}\n"
    )
    return json_path, md_path
