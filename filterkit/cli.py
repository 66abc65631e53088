"""The ``filterkit`` command: parse, load the recipe, run. Each command's work lives in its own module."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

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

    return check(args.recipe)


def _recipe_show(args: argparse.Namespace) -> int:
    from filterkit.commands.recipe import show

    return show(args.recipe)


def _not_built(name: str) -> Handler:
    def handler(args: argparse.Namespace) -> int:
        print(f"filterkit {name}: not built yet in this version of filterkit", file=sys.stderr)
        return 3

    return handler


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
    p = _parser(recipe_sub, "show", "Print the fully resolved recipe (after extends, with defaults) as YAML.",
                "filterkit recipe show recipes/synthetic/convgru.yaml", _recipe_show)
    p.add_argument("recipe")

    for name, help, example in (
        ("train", "Train the recipe's stages.", "filterkit train recipes/synthetic/mcds_vss.yaml"),
        ("eval", "Evaluate checkpoints.", "filterkit eval RECIPE --checkpoint CKPT"),
        ("infer", "Run a trained filter online on a video.", "filterkit infer --checkpoint CKPT video.mp4 --out DIR"),
        ("synth", "Render synthetic scenes.", "filterkit synth --out data/synth --sequences 8 --frames 30"),
        ("summary", "Parameters of each paper module.", "filterkit summary recipes/cityscapes/mcds_vss_r18.yaml"),
        ("bench", "Time every module.", "filterkit bench recipes/cityscapes/mcds_vss_r18.yaml --size 256x512"),
    ):
        p = _parser(sub, name, help, example, _not_built(name))
        p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``filterkit`` console script; user errors exit 2 without a traceback."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except FilterkitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
