"""Temporal consistency and accuracy of a trained filter run with other skip memories (``model.skip_memory``,
docs/model.md): the share of the segmentation decoder's skips taken from the previous frame's, moved by the filter's
own predict steps.

For each ``--memory U`` the checkpoint's trained modules are loaded into its recipe's filter with
``skip_memory: U`` and evaluated beside the per-frame model, as the README's command evaluates them; the weights
are the checkpoint's, whatever memory they were trained with. Prints the table of each memory, beside the per-frame
model.

    PYTHONPATH=. python benchmarks/skip_memory.py RECIPE STAGE1_CKPT FILTER_CKPT --out DIR [--memory U ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from oracle_geometry import table

from filterkit.api import checkpoint_recipe
from filterkit.eval.run import evaluate
from filterkit.recipe import load_recipe
from filterkit.train.checkpoint import read_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", type=Path, help="the recipe whose data and evaluation protocol are used")
    parser.add_argument("stage1", type=Path, help="the stage-1 checkpoint the per-frame model is evaluated from")
    parser.add_argument("filter", type=Path, help="the trained filter (its final checkpoint)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--memory", type=float, nargs="+", default=[0.3], metavar="U")
    parser.add_argument("--per-frame-recipe", type=Path, default=Path("recipes/synthetic/per_frame.yaml"))
    args = parser.parse_args()
    if not all(0.0 <= u < 1.0 for u in args.memory):
        parser.error(f"--memory: expected values in [0, 1), got {args.memory}")
    own = checkpoint_recipe(read_checkpoint(args.filter))
    recipe, per_frame, summary = load_recipe(args.recipe), load_recipe(args.per_frame_recipe), {}
    for u in args.memory:
        changed = own.model_copy(update={"model": own.model.model_copy(update={"skip_memory": u})})
        results = evaluate(recipe, [args.stage1, args.filter], names=["per-frame", f"skip memory {u}"],
                           out=args.out / f"eval_{u}", recipes=[per_frame, changed], progress=False)
        summary.update(table(results["models"]))
    (args.out / "skip_memory.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
