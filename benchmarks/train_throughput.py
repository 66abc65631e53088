"""Training throughput: samples/s of each stage on the CPU, and of two gloo processes against one.

Each stage runs ``--warmup + --steps`` steps from a freshly built model (throughput does not depend on the weights);
samples/s is counted over the steps after the warm-up, from the stage's ``metrics.jsonl``. Every clip of the
training split is fetched once before the stage starts, so that rendering the synthetic scenes (the dataset's
in-memory cache fills during the first epoch of a real run) is not timed; ``--dataset-args`` overrides the dataset's
arguments (by default 4 training sequences, which is enough clips for the timed steps). The DDP comparison runs one
stage under ``torchrun --nproc_per_node 2`` (half of torch's threads per process) against one process with as many
threads as the two together, both with the same global batch; it needs at least 2 threads and is left out with
fewer. Stages keep no lock-in check (too few steps for one).

    OMP_NUM_THREADS=2 PYTHONPATH=. .venv/bin/python benchmarks/train_throughput.py \
        --recipe recipes/synthetic/mcds_vss.yaml
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
import yaml

from filterkit.arguments import parse_size, whole_number

REPO = Path(__file__).resolve().parents[1]


def size_or_keep(text: str) -> tuple[int, int] | None:
    """``--size``: ``HxW`` as :func:`~filterkit.arguments.parse_size` reads it, or None for ``''``."""
    return parse_size(text) if text else None


def stage_recipe(recipe: Path, folder: Path, steps: int, dataset_args: dict) -> Path:
    """A recipe extending ``recipe`` with ``steps`` per stage and no lock-in check, logging every step, output in
    ``folder``."""
    from filterkit.recipe.load import resolve

    names = [s["name"] for s in resolve(recipe).get("stages", [])]
    data: dict = {"extends": str(recipe.resolve()),
                  "stages": [{"name": n, "steps": steps, "lock_in": None} for n in names],
                  "output": {"dir": str(folder / "out"), "log_every": 1, "checkpoint_every": 10**9}}
    if dataset_args:
        data["data"] = {"dataset": {"name": _dataset_name(recipe), "args": dataset_args}}
    path = folder / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _dataset_name(recipe: Path) -> str:
    from filterkit.recipe.load import load_recipe

    return load_recipe(recipe).data.dataset.name


def run_one_stage(recipe_path: Path, index: int) -> None:
    """Trains stage ``index`` (0-based) from a fresh model; under torchrun every rank calls this."""
    from filterkit.recipe.load import dump_recipe, load_recipe
    from filterkit.train import checkpoint as ckpt
    from filterkit.train import distributed as dist
    from filterkit.train.engine import build_model
    from filterkit.train.loop import run_stage
    from filterkit.train.run import Run

    recipe = load_recipe(recipe_path)
    ctx = dist.setup("cpu")
    try:
        text = dump_recipe(recipe)
        run = Run(recipe, text, ckpt.recipe_hash(text), Path(recipe.output.dir), ctx)
        clips = run.dataset(recipe.data.train_split, recipe.stages[index].frames, augment=True)
        for i in range(len(clips)):  # fill the dataset's cache: rendering is not training
            clips[i]
        run_stage(run, build_model(recipe, ctx.device), index)
    finally:
        dist.teardown(ctx)


def samples_per_s(metrics: Path, stage_index: int, warmup: int) -> float:
    """Samples/s over the logged steps after the warm-up: total samples over total time."""
    lines = [json.loads(x) for x in metrics.read_text().splitlines()]
    steps = [x for x in lines if x["stage_index"] == stage_index + 1 and x["step"] > warmup]
    return len(steps) / sum(1.0 / x["samples_per_s"] for x in steps)


def measure(recipe_path: Path, index: int, warmup: int, processes: int, threads: int) -> float:
    """Runs one stage in a fresh interpreter (or under torchrun) and returns its samples/s."""
    out = Path(yaml.safe_load(recipe_path.read_text())["output"]["dir"])
    (out / "metrics.jsonl").unlink(missing_ok=True)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": str(threads)}
    worker = [str(Path(__file__).resolve()), "--worker", str(recipe_path), str(index)]
    if processes == 1:
        cmd = [sys.executable, *worker]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(processes),
               *worker]
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    for folder in out.iterdir():
        if folder.is_dir():
            for f in folder.glob("*.pt"):
                f.unlink()
    return samples_per_s(out / "metrics.jsonl", index, warmup)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", type=Path, default=REPO / "recipes" / "synthetic" / "mcds_vss.yaml")
    parser.add_argument("--size", type=size_or_keep, default="128x256",
                        help="HxW of the clips (the dataset's size argument); '' keeps")
    parser.add_argument("--dataset-args", default='{"sequences": {"train": 4, "val": 1, "test": 1}}',
                        help="JSON merged into the dataset's arguments")
    parser.add_argument("--steps", type=whole_number(1), default=10, help="timed steps per stage")
    parser.add_argument("--warmup", type=whole_number(0), default=3)
    parser.add_argument("--ddp-stage", type=whole_number(1), default=1,
                        help="1-based stage of the 1 vs 2 processes comparison")
    parser.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        run_one_stage(Path(args.worker[0]), int(args.worker[1]))
        return

    from filterkit.recipe.load import load_recipe

    dataset_args = json.loads(args.dataset_args)
    if args.size:
        dataset_args["size"] = list(args.size)
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory() as tmp:
        path = stage_recipe(args.recipe, Path(tmp), args.warmup + args.steps, dataset_args)
        recipe = load_recipe(path)
        if args.ddp_stage > len(recipe.stages):
            parser.error(f"--ddp-stage: the recipe has {len(recipe.stages)} stages, got {args.ddp_stage}")
        print(f"recipe {args.recipe.name}, dataset args {dataset_args}, {threads} threads, "
              f"{args.steps} timed steps after {args.warmup}")
        print("| stage | frames | batch | samples/s | steps/s |\n| --- | --- | --- | --- | --- |")
        for i, spec in enumerate(recipe.stages):
            sps = measure(path, i, args.warmup, 1, threads)
            print(f"| {i + 1} {spec.name} | {len(spec.frames)} | {spec.batch_size} | {sps:.2f} | "
                  f"{sps / spec.batch_size:.2f} |", flush=True)
        per = threads // 2
        if per < 1:
            print(f"\nthe 1 vs 2 processes comparison is left out: it needs at least 2 threads, got {threads}")
            return
        i = args.ddp_stage - 1
        spec = recipe.stages[i]
        one = measure(path, i, args.warmup, 1, 2 * per)
        two = measure(path, i, args.warmup, 2, per)
        print(f"\nstage {i + 1} {spec.name}, global batch {spec.batch_size}:")
        print("| processes | threads each | samples/s |\n| --- | --- | --- |")
        print(f"| 1 | {2 * per} | {one:.2f} |\n| 2 (gloo) | {per} | {two:.2f} |")
        print(f"scaling 2 processes / 1: {two / one:.2f}x")


if __name__ == "__main__":
    main()
