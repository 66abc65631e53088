"""``filterkit recipe check|show``."""

from __future__ import annotations

from pathlib import Path

from filterkit.errors import DataError, FilterkitError, RecipeError
from filterkit.recipe import dump_recipe, load_recipe


def summarize(recipe) -> str:
    """One line that says what a valid recipe builds and trains."""
    m = recipe.model
    predict = ", ".join(p.name for p in m.predict) or "none (per-frame)"
    stages = ", ".join(s.name for s in recipe.stages) or "none"
    return (f"backbone {m.backbone.name}, predict [{predict}], fusion {m.fusion.name}; "
            f"dataset {recipe.data.dataset.name}; {len(recipe.stages)} stage(s): {stages}")


def check(path: str | Path, data: bool = True, all_data: bool = False) -> int:
    """Validates a recipe, builds its filter (a plugin that cannot be built with the recipe's arguments is an error
    too), runs the checks of each stage that training runs before its first step (frames and terms, trainable
    modules, BatchNorm and the batch of one process, the flow teacher built; with ``data``, also those that read
    the data: each stage's training data hold a batch of its clips, its first training and validation clips read and
    have a size the filter runs on, a teacher of ground truth finds it, each stage's objective runs on its first
    clip), builds the evaluation's flow teacher and (with ``data``) its sequences (a note where there are none),
    and prints a one-line summary;
    errors raise RecipeError or FilterkitError, exit 2. With ``all_data`` it then reads every clip of each split and
    frames the stages read (:mod:`filterkit.train.data_scan`) and exits 2 with every clip that cannot be read
    listed."""
    import torch  # and the plugins: only once the recipe validates

    from filterkit.eval.run import evaluation_sequences
    from filterkit.filter.build import build_filter, build_teacher
    from filterkit.train import checkpoint
    from filterkit.train.data_scan import read_every_clip
    from filterkit.train.distributed import Distributed
    from filterkit.train.run import Run
    from filterkit.train.start_checks import CPU_CHECK_PIXELS, check_stages

    recipe = load_recipe(path)
    try:
        # the stages' objectives run on a GPU where there is one (and the recipe allows it), as training runs them
        gpu = torch.cuda.is_available() and recipe.device != "cpu"
        model = build_filter(recipe.model).to("cuda" if gpu else "cpu")
        text = dump_recipe(recipe)
        run = Run(recipe, text, checkpoint.recipe_hash(text), Path(recipe.output.dir), Distributed())
        stopped = None  # with all_data, a broken clip found by the checks: every clip is read and listed
        try:
            notes = check_stages(run, model, list(range(len(recipe.stages))), data,
                                 max_pixels=None if gpu else CPU_CHECK_PIXELS)
            for note in notes:
                print(f"{path}: note: {note}")
        except DataError as exc:
            if not all_data:
                raise
            stopped = exc
        if recipe.eval.flow_teacher is not None:
            build_teacher(recipe.eval.flow_teacher, "eval.flow_teacher")
        if data:
            try:
                evaluation_sequences(recipe)
            except DataError as exc:  # a recipe may train without ever being evaluated
                print(f"{path}: note: `filterkit eval` of this recipe would fail: {exc.user_message()}")
        problems = read_every_clip(recipe, model.stride, lambda line: print(f"{path}: {line}")) if all_data else []
    except RecipeError as exc:
        raise exc.located(path) from None
    except FilterkitError as exc:
        raise FilterkitError(f"{path}: {exc.user_message()}") from exc
    if problems:
        also = [] if stopped is None else [f"{path}: and the checks before training stopped at: {stopped}"]
        raise DataError("\n".join([f"{path}: {len(problems)} clip(s) cannot be used:", *problems, *also]))
    if stopped is not None:
        raise DataError(f"{path}: {stopped}") from stopped
    checked = " (every clip read)" if all_data else "" if data else " (the data not read: --no-data)"
    print(f"{path}: valid{checked}: {summarize(recipe)}")
    return 0


def show(path: str | Path) -> int:
    """Prints the resolved recipe as YAML (what the plugins print when they are imported goes to stderr)."""
    from filterkit.outputs import plugin_prints_to_stderr

    with plugin_prints_to_stderr():
        text = dump_recipe(load_recipe(path))
    print(text, end="")
    return 0
