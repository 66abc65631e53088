"""Where the TC of evaluated models differs: TC over all, shared and segmented classes, and per class.

Reads the ``results.json`` of ``filterkit eval`` runs (or the ``eval/results.json`` of ``filterkit reproduce``
runs) and prints, per file and model, TC (the mean over the classes the model predicts), the shared-class TC
(over the classes every model of the file predicts) and the TC over the classes that every model also segments
with an IoU of at least ``--min-iou`` (a class no model segments has a TC that measures only how stray pixels of
that class move). ``--per-class`` adds each class's TC and IoU per model.

    PYTHONPATH=. python benchmarks/tc_by_class.py runs/main2/eval/results.json [...] [--min-iou 0.05] [--per-class]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from filterkit.eval.report import shared_class_tc, shared_classes


def percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path)
    parser.add_argument("--min-iou", type=float, default=0.05)
    parser.add_argument("--per-class", action="store_true")
    args = parser.parse_args()

    print(f"| results | model | TC | shared-class TC | TC, classes with IoU >= {args.min_iou} (count) |")
    print("|---|---|---:|---:|---:|")
    per_class = []
    for path in args.results:
        models = json.loads(path.read_text())["models"]
        shared, segmented = shared_class_tc(models), shared_class_tc(models, args.min_iou)
        count = len(shared_classes(models, args.min_iou))
        for name, m in models.items():
            print(f"| {path} | {name} | {percent(m['temporal_consistency']['tc'])} | {percent(shared[name])} | "
                  f"{percent(segmented[name])} ({count}) |")
            per_class.append((path, name, m))
    if args.per_class:
        classes = list(per_class[0][2]["segmentation"]["iou"])
        print("\n| results | model | " + " | ".join(classes) + " |")
        print("|---|---|" + "---:|" * len(classes))
        for path, name, m in per_class:
            cells = [f"{percent(m['temporal_consistency']['tc_per_class'].get(c))} / "
                     f"{percent(m['segmentation']['iou'].get(c))}" for c in classes]
            print(f"| {path} | {name} (TC / IoU) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
