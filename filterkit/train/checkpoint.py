"""Training checkpoints that survive a kill: atomic writes, newest-complete resume, module-wise compatibility.

A checkpoint is one ``torch.save`` file of plain containers and tensors, so ``torch.load(path, weights_only=True)``
reads it without running any pickled code::

    {"format": "filterkit-checkpoint/1",
     "stage": "geometry", "stage_index": 0, "step": 200, "steps": 2000, "skipped": 0, "clips": 800,
     "complete": False,
     "model": model.state_dict(), "module_prefixes": {"image_encoder": "encoder", ...},
     "optimizer": ..., "scheduler": ..., "rng": [one RNG state per rank], "world_size": 2,
     "recipe": "<the resolved recipe as YAML>", "recipe_hash": "<sha256 of it>"}

It is written atomically (:func:`filterkit.outputs.write_atomic`): a kill at any moment leaves either the previous
file or the new one, never half of one.
:func:`find_resumable` still tries every candidate, newest first, and skips files that do not load (a disk that
filled up, a copy cut short). ``skipped`` counts the steps before ``step`` that a non-finite loss skipped, ``clips``
the clips of each process's stream that the steps took (where a resumed stage continues it).
"""

from __future__ import annotations

import hashlib
import pickle
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from torch import Tensor, nn

from filterkit.errors import CheckpointError
from filterkit.outputs import write_atomic

FORMAT = "filterkit-checkpoint/1"
STEP_NAME = "step_{step:07d}.pt"
FINAL_NAME = "final.pt"
_STEP_RE = re.compile(r"^step_(\d+)\.pt$")
#: Keys every checkpoint has; a file without them is not a filterkit checkpoint.
REQUIRED = ("format", "stage", "stage_index", "step", "steps", "complete", "model", "module_prefixes", "recipe_hash")


def recipe_hash(recipe_yaml: str) -> str:
    """SHA-256 (hex) of the resolved recipe text, stored with every checkpoint."""
    return hashlib.sha256(recipe_yaml.encode("utf-8")).hexdigest()


def module_prefixes(model: nn.Module) -> dict[str, str]:
    """State-dict prefix of each paper module of a filter, e.g. ``{"image_encoder": "encoder"}``.

    Args:
        model: a filter with ``paper_modules() -> dict[str, nn.Module]`` (``filterkit/filter``).
    """
    names = {id(m): name for name, m in model.named_modules()}
    return {paper: names[id(m)] for paper, m in model.paper_modules().items()}


def rng_state(device: torch.device | None = None) -> dict[str, Any]:
    """The state of every random number generator the training step draws from: python's, numpy's, torch's and,
    for a process that trains on a GPU (``device``), that GPU's (a node may show another process fewer GPUs when it
    resumes)."""
    np_state = np.random.get_state(legacy=False)
    on_gpu = device is not None and device.type == "cuda"
    return {
        "python": random.getstate(),
        "numpy": {"key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)), "pos": np_state["state"]["pos"],
                  "has_gauss": np_state["has_gauss"], "gauss": np_state["gauss"]},
        "torch": torch.get_rng_state(),
        "cuda": [torch.cuda.get_rng_state(device)] if on_gpu else [],
    }


def set_rng_state(state: dict[str, Any], device: torch.device | None = None) -> None:
    """Restores what :func:`rng_state` returned, the GPU's state on ``device`` (a state of every GPU of the node,
    as older checkpoints hold, gives it the entry of that GPU's index)."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    n = state["numpy"]
    np.random.set_state({"bit_generator": "MT19937", "state": {"key": n["key"].numpy().astype(np.uint32),
                                                               "pos": n["pos"]},
                         "has_gauss": n["has_gauss"], "gauss": n["gauss"]})
    torch.set_rng_state(state["torch"])
    cuda = state["cuda"]
    if cuda and device is not None and device.type == "cuda":
        mine = cuda[0] if len(cuda) == 1 else dict(enumerate(cuda)).get(device.index or 0)
        if mine is not None:
            torch.cuda.set_rng_state(mine, device)


def save_atomic(payload: dict[str, Any], path: Path) -> Path:
    """Writes ``payload`` with ``torch.save`` to ``path`` atomically (:func:`write_atomic`)."""
    return write_atomic(path, lambda f: torch.save(payload, f))


def read_checkpoint(path: Path) -> dict[str, Any]:
    """Loads a checkpoint on the CPU with ``weights_only=True``.

    Raises:
        CheckpointError: the file is missing, truncated or corrupt (unreadable, or weights that are not finite), or
            not a filterkit checkpoint (names the path).
    """
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except pickle.UnpicklingError as exc:  # torch's advice to load with weights_only=False is not ours to give
        found = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\.\s|\n|$)", str(exc))
        raise CheckpointError(f"{path}: not a checkpoint: no file torch.save wrote, or one holding objects other "
                              f"than tensors and plain values ({found.group(1) if found else exc})") from exc
    except Exception as exc:  # torch raises RuntimeError, EOFError, OSError... for a damaged file
        why = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, PermissionError) or not path.is_file():  # a folder, a path through a file, a link loop
            raise CheckpointError(f"{path}: cannot read checkpoint ({why})") from None
        with open(path, "rb") as file:
            start = file.read(4)
        if not start.startswith((b"PK", b"\x80")):  # torch.save writes a zip archive (a pickle before torch 1.6)
            raise CheckpointError(f"{path}: not a checkpoint: no file torch.save wrote (it begins with {start!r}; a "
                                  "recipe, or another file?)") from None
        raise CheckpointError(f"{path}: cannot read checkpoint: cut short or corrupt ({path.stat().st_size} bytes; "
                              f"{why})") from exc
    missing = [k for k in REQUIRED if not isinstance(payload, dict) or k not in payload]
    if missing or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file (missing {', '.join(missing) or 'format tag'})")
    weights = payload["model"] if isinstance(payload["model"], dict) else {}
    damaged = [k for k, v in weights.items() if torch.is_tensor(v) and v.is_floating_point() and not v.isfinite().all()]
    if damaged:  # e.g. bytes changed on disk: such weights would poison every state they reach
        raise CheckpointError(f"{path}: corrupt checkpoint, {len(damaged)} tensor(s) hold values that are not finite "
                              f"({', '.join(damaged[:3])}{', ...' if len(damaged) > 3 else ''})")
    return payload


def step_checkpoints(folder: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the step checkpoints in a stage folder, newest first."""
    found = [(int(m.group(1)), p) for p in folder.glob("step_*.pt") if (m := _STEP_RE.match(p.name))]
    return sorted(found, reverse=True)


def find_resumable(folder: Path, log=print) -> dict[str, Any] | None:
    """The newest checkpoint of a stage folder that loads completely (``final.pt`` first), or None.

    Files that do not load are reported through ``log`` and skipped, so a truncated file is never resumed from.
    """
    candidates = [folder / FINAL_NAME] if (folder / FINAL_NAME).exists() else []
    candidates += [p for _, p in step_checkpoints(folder)]
    for path in candidates:
        try:
            payload = read_checkpoint(path)
        except CheckpointError as exc:
            log(f"skipping damaged checkpoint: {exc}")
            continue
        payload["path"] = str(path)
        return payload
    return None


def prune_step_checkpoints(folder: Path, keep: int) -> None:
    """Deletes all but the ``keep`` newest step checkpoints of a stage folder."""
    for _, path in step_checkpoints(folder)[keep:]:
        path.unlink(missing_ok=True)


def _owner(key: str, prefixes: dict[str, str]) -> str:
    """The paper module whose state-dict prefix is the longest prefix of ``key``."""
    matches = [(len(p), m) for m, p in prefixes.items() if key == p or key.startswith(p + ".")]
    return max(matches)[1] if matches else "(outside the paper modules)"


def check_compatible(model: nn.Module, checkpoint: dict[str, Any]) -> None:
    """Checks that a checkpoint's weights fit a model, tensor by tensor, and reports misfits per paper module.

    Raises:
        CheckpointError: naming each paper module with missing, unexpected or differently shaped tensors, the
            checkpoint's path, stage and recipe hash.
    """
    own, theirs = model.state_dict(), checkpoint["model"]
    ours_p, theirs_p = module_prefixes(model), checkpoint["module_prefixes"]
    problems: dict[str, list[str]] = {}
    for key, problem in _tensor_misfits(own, theirs):
        problems.setdefault(_owner(key, ours_p if key in own else theirs_p), []).append(problem)
    for paper in set(theirs_p) ^ set(ours_p):
        where = "the checkpoint" if paper in theirs_p else "this model"
        problems.setdefault(paper, []).insert(0, f"present only in {where}")
    if problems:
        raise CheckpointError(
            f"{checkpoint.get('path', 'checkpoint')} (stage {checkpoint['stage']!r}, recipe "
            f"{checkpoint['recipe_hash'][:12]}) does not fit this model; mismatching paper modules: "
            f"{', '.join(sorted(problems))}\n" + _problem_lines(problems))


def _tensor_misfits(own: dict[str, Tensor], theirs: dict[str, Tensor]) -> list[tuple[str, str]]:
    """``(key, problem)`` for each tensor of a model's state ``own`` that the checkpoint's state ``theirs`` lacks,
    has of another shape, or has and the model lacks, sorted by key."""
    found = [(k, f"{k!r} missing from the checkpoint") for k in own.keys() - theirs.keys()]
    found += [(k, f"{k!r} not in this model") for k in theirs.keys() - own.keys()]
    found += [(k, f"{k!r} has shape {tuple(theirs[k].shape)} in the checkpoint, {tuple(own[k].shape)} here")
              for k in own.keys() & theirs.keys() if tuple(own[k].shape) != tuple(theirs[k].shape)]
    return sorted(found)


def _problem_lines(problems: dict[str, list[str]]) -> str:
    return "\n".join(f"  {m}: {len(p)} problem(s), e.g. {'; '.join(p[:2])}" for m, p in sorted(problems.items()))


def load_weights(model: nn.Module, path: str | Path) -> dict[str, Any]:
    """Loads the model weights of a checkpoint (for evaluation, inference, or the next training stage).

    Args:
        model: the filter built from the recipe.
        path: a checkpoint written by ``filterkit train`` (``OUTPUT/<stage>/final.pt`` or a step checkpoint).

    Returns:
        The checkpoint (its ``model`` entry already loaded into ``model``).

    Raises:
        CheckpointError: the file is damaged, or it was written for a model of another recipe (naming the paper
            modules that differ).
    """
    checkpoint = read_checkpoint(Path(path))
    checkpoint.setdefault("path", str(path))
    check_compatible(model, checkpoint)
    model.load_state_dict(checkpoint["model"])
    return checkpoint


def trained_modules(checkpoint: dict[str, Any]) -> list[str]:
    """The paper modules that the checkpoint's stage and the stages before it trained (from its stored recipe).

    Raises:
        CheckpointError: the checkpoint stores no recipe.
    """
    if "recipe" not in checkpoint:
        raise CheckpointError(f"{checkpoint.get('path', 'checkpoint')}: stores no recipe, so which modules its stages "
                              "trained is unknown")
    stages = yaml.safe_load(checkpoint["recipe"])["stages"][: checkpoint["stage_index"] + 1]
    return sorted({m for stage in stages for m in stage["trainable"]})


def load_trained_modules(model: nn.Module, path: str | Path) -> list[str]:
    """Loads the modules a checkpoint has trained into a filter of another recipe that shares them.

    This starts an ablation from the stage-1 weights of the full model, or evaluates the stage-1 model as the
    per-frame baseline (the paper's filter-design table: "given the same DeepLabV3+ model trained with the SSL
    procedure"). Modules the checkpoint has not trained yet, and those the model lacks, are left as they are.

    Returns:
        The paper modules that were loaded.

    Raises:
        CheckpointError: a trained module of the checkpoint that the model has does not fit it tensor for tensor.
    """
    checkpoint = read_checkpoint(Path(path))
    checkpoint.setdefault("path", str(path))
    own, theirs = model.state_dict(), checkpoint["model"]
    ours_p, theirs_p = module_prefixes(model), checkpoint["module_prefixes"]
    loaded, problems = [], {}
    for paper in trained_modules(checkpoint):
        if paper not in ours_p:
            continue
        misfits = _tensor_misfits({k: v for k, v in own.items() if _owner(k, ours_p) == paper},
                                  {k: v for k, v in theirs.items() if _owner(k, theirs_p) == paper})
        if misfits:
            problems[paper] = [problem for _, problem in misfits]
        loaded.append(paper)
    if problems:
        raise CheckpointError(f"{path} (stage {checkpoint['stage']!r}): the trained modules do not fit this model: "
                              f"{', '.join(sorted(problems))}\n" + _problem_lines(problems))
    state = {k: v for k, v in theirs.items() if _owner(k, theirs_p) in loaded}
    model.load_state_dict({**own, **state})
    return loaded
