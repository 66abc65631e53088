"""The ``filterkit`` command: parse, load the recipe, run. Each command's work lives in its own module."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from filterkit import arguments
from filterkit.errors import FilterkitError

Handler = Callable[[argparse.Namespace], int | None]


def _parser(sub: argparse._SubParsersAction, name: str, help: str, example: str, handler: Handler
            ) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        name, help=help, description=f"{help}\n\nExample:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.set_defaults(handler=handler)
    return parser


def _plugins(args: argparse.Namespace) -> int:
    from filterkit.commands.plugins import run_plugins

    return run_plugins(as_json=args.json, load=not args.no_import)


def _recipe_check(args: argparse.Namespace) -> int:
    from filterkit.commands.recipe import check

    return check(args.recipe, data=not args.no_data, all_data=args.all_data)


def _recipe_show(args: argparse.Namespace) -> int:
    from filterkit.commands.recipe import show

    return show(args.recipe)


def _train(args: argparse.Namespace) -> int:
    from filterkit.recipe import load_recipe
    from filterkit.train.engine import train

    stage = int(args.stage) if args.stage and args.stage.isdigit() else args.stage
    train(load_recipe(args.recipe), args.recipe, stage=stage, resume=args.resume, output=args.output, init=args.init)
    return 0


def _synth(args: argparse.Namespace) -> int:
    from filterkit.data.synthetic.writer import write_dataset

    try:
        write_dataset(args.out, args.sequences, args.frames, args.size, args.seed)
    except ValueError as exc:
        raise FilterkitError(f"filterkit synth --{exc}") from None
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from filterkit.reproduce import RECIPES, reproduce

    reproduce(Path(args.out), ablations=args.ablations, recipes=Path(args.recipes) if args.recipes else RECIPES)
    return 0


def _summary(args: argparse.Namespace) -> int:
    from filterkit.commands.summary import run_summary

    return run_summary(args.recipe, as_json=args.json, paper=args.paper)


def _delegated(sub: argparse._SubParsersAction, name: str, module: str, help: str, example: str) -> None:
    """A subcommand whose arguments are in :mod:`filterkit.arguments` and whose ``main(args)`` is in ``module``.

    The module (and torch with it) is imported only when the subcommand runs.
    """

    def handler(args: argparse.Namespace) -> int:
        return importlib.import_module(module).main(args)

    getattr(arguments, f"add_{name}_arguments")(_parser(sub, name, help, example, handler))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="filterkit",
        description="Structured recurrent filters over video; MCDS-VSS.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _parser(sub, "plugins", "List every plugin group, registered name, its distribution, and broken entry points.",
                "filterkit plugins --json", _plugins)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-import", action="store_true", help="list names only; do not import plugins to check them")

    recipe = sub.add_parser("recipe", help="Check or show a recipe.", description="Check or show a recipe.")
    recipe_sub = recipe.add_subparsers(dest="recipe_command", required=True, metavar="ACTION")
    p = _parser(recipe_sub, "check", "Validate a recipe: exit 0 with a summary, or exit 2 with every error located.",
                "filterkit recipe check recipes/synthetic/mcds_vss.yaml", _recipe_check)
    p.add_argument("recipe")
    data = p.add_mutually_exclusive_group()
    data.add_argument("--no-data", action="store_true",
                      help="skip the checks that read the data (where the data are elsewhere)")
    data.add_argument("--all-data", action="store_true",
                      help="also read every clip of every split the stages read, and list each that cannot be used "
                           "(a new download; training reads only the first clip of each before it starts)")
    p = _parser(recipe_sub, "show", "Print the fully resolved recipe (after extends, with defaults) as YAML.",
                "filterkit recipe show recipes/synthetic/convgru.yaml", _recipe_show)
    p.add_argument("recipe")

    p = _parser(sub, "train", "Train the recipe's stages, each from the previous stage's checkpoint.",
                "filterkit train recipes/synthetic/mcds_vss.yaml --resume", _train)
    p.add_argument("recipe")
    p.add_argument("--stage", help="run (or resume) only this stage: its 1-based index or its name")
    p.add_argument("--resume", action="store_true", help="continue from the newest complete checkpoint")
    p.add_argument("--output", help="output folder (default: the recipe's output.dir)")
    p.add_argument("--init", help="start the first stage run from the trained modules of this checkpoint (of any "
                                  "recipe), e.g. an ablation from the full model's stage-1 weights")

    p = _parser(sub, "synth", "Render synthetic moving-camera scenes with full ground truth to a folder.",
                "filterkit synth --out data/synth --sequences 8 --frames 30 --size 128x256 --seed 0", _synth)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--sequences", type=int, default=4)
    p.add_argument("--frames", type=int, default=30, help="frames per sequence")
    p.add_argument("--size", type=arguments.parse_size, default=(128, 256), help="HxW, default 128x256")
    p.add_argument("--seed", type=int, default=0, help="seed of the first sequence (val: 1000000+, test: 2000000+)")

    p = _parser(sub, "reproduce", "The main job: train MCDS-VSS and compare it with the per-frame model on synthetic "
                "scenes; writes results.md, results.json, panels and loss curves.",
                "filterkit reproduce --out runs/main --ablations", _reproduce)
    p.add_argument("--out", default="runs/main", help="output folder (a killed run continues when run again)")
    p.add_argument("--ablations", action="store_true", help="also train and compare convgru, flow_only, geom_only")
    p.add_argument("--recipes", help="folder with mcds_vss.yaml, per_frame.yaml (and the ablations); default: "
                                     "recipes/synthetic, installed with filterkit")

    p = _parser(sub, "summary", "Build the recipe's model (no data) and count the parameters of each paper module.",
                "filterkit summary recipes/cityscapes/mcds_vss_r18.yaml --json", _summary)
    p.add_argument("recipe")
    p.add_argument("--json", action="store_true", help="one JSON object with the module names and total")
    p.add_argument("--paper", choices=("deeplabv3plus_r18", "hrnetv2_w18"),
                   help="also the paper's count of each module (its appendix table of that variant)")

    for name, module, help, example in (
        ("eval", "filterkit.eval.run", "Evaluate checkpoints online over a split: mIoU, TC, depth, pose and flow.",
         "filterkit eval recipes/synthetic/mcds_vss.yaml --checkpoint runs/synthetic/mcds_vss/temporal/final.pt"),
        ("infer", "filterkit.infer", "Run a trained filter online on a video or a folder of frames.",
         "filterkit infer --checkpoint CKPT video.mp4 --out DIR --intrinsics 2262.5,2265.3,1096.9,513.1"),
        ("bench", "filterkit.bench.run", "Time and count every module of the filter and of the per-frame model.",
         "filterkit bench recipes/cityscapes/mcds_vss_r18.yaml --size 256x512"),
    ):
        _delegated(sub, name, module, help, example)
    return parser


def _rank() -> str:
    """``rank R: `` in a process of a ``torchrun`` job of several, each of which says its own errors; else empty."""
    return f"rank {os.environ.get('RANK', '0')}: " if int(os.environ.get("WORLD_SIZE", "1")) > 1 else ""


def _tell_torchrun(exc: BaseException) -> None:
    """Writes the error to the file ``torchrun`` gives each process (``TORCHELASTIC_ERROR_FILE``), so that its summary
    of the failed processes says it, with the time it was raised (a filterkit error as its message says it); a file
    that cannot be written leaves the error as it is."""
    if os.environ.get("TORCHELASTIC_ERROR_FILE"):
        from torch.distributed.elastic.multiprocessing.errors import ErrorHandler

        told = FilterkitError(exc.user_message()) if isinstance(exc, FilterkitError) else exc
        try:
            ErrorHandler().record_exception(told)
        except OSError as unwritten:
            print(f"note: torchrun's error file cannot be written: {unwritten}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``filterkit`` console script; user errors exit 2 without a traceback. In a ``torchrun``
    job an error names its process's rank, on a line of its own, and goes to ``torchrun``'s summary too (any other
    exception as well, with its traceback: the other processes then stop in a collective operation)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except FilterkitError as exc:
        rank = _rank()
        line = f"error: {rank}{exc.user_message()}"
        print(f"\n{line}" if rank else line, file=sys.stderr)  # not after another process's progress bar
        _tell_torchrun(exc)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away, e.g. `filterkit plugins | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes
        return 141
    except Exception as exc:  # a defect, or another process's failure seen in a collective operation
        _tell_torchrun(exc)
        raise


if __name__ == "__main__":
    sys.exit(main())
