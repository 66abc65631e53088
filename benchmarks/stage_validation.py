"""The numbers a stage prints at its end, for a checkpoint trained earlier: its validation on clips spread evenly
over the validation split (``filterkit.train.validate.validate_stage``), with the stage's frames, loss terms and
flow teacher from RECIPE.

    PYTHONPATH=. python benchmarks/stage_validation.py RECIPE CHECKPOINT STAGE [--batches N]

e.g. ``recipes/synthetic/mcds_vss.yaml runs/main/mcds_vss/ego_filter/final.pt ego_filter``.
"""

from __future__ import annotations

import argparse

from filterkit.api import load_model
from filterkit.recipe import load_recipe
from filterkit.train.data import build_dataset
from filterkit.train.start_checks import stage_teacher
from filterkit.train.objectives import StageObjective
from filterkit.train.validate import VALIDATION_BATCHES, validate_stage


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe")
    parser.add_argument("checkpoint")
    parser.add_argument("stage", help="the stage's name in RECIPE")
    parser.add_argument("--batches", type=int, default=VALIDATION_BATCHES, help="batches of the stage's batch size")
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    names = [s.name for s in recipe.stages]
    if args.stage not in names:
        parser.error(f"stage {args.stage!r} is not in {args.recipe}; its stages are {names}")
    spec = recipe.stages[names.index(args.stage)]
    model = load_model(args.checkpoint, device="cpu")[0]
    device = next(model.parameters()).device
    loc = f"stages.{names.index(args.stage)}"
    objective = StageObjective(model, spec, stage_teacher(spec, device, loc), loc)
    data = build_dataset(recipe.data, recipe.data.val_split, spec.frames, recipe.seed, augment=False)
    for name, value in validate_stage(objective, data, spec.batch_size, device, args.batches).items():
        print(f"{name}: {value:.4f}")


if __name__ == "__main__":
    main()
