"""Checkpoints: atomic files read with weights_only, newest complete one found, mismatches named per module."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from filterkit.errors import CheckpointError, RecipeError
from filterkit.recipe.schema import StageSpec
from filterkit.train import checkpoint as ckpt
from filterkit.train.run import check_steps_left, clips_taken, restore_stage
from filterkit.train.stages import build_optimizer, build_scheduler


def payload(model, step: int, complete: bool = False) -> dict:
    return {"format": ckpt.FORMAT, "stage": "s", "stage_index": 0, "step": step, "steps": 10, "complete": complete,
            "model": model.state_dict(), "module_prefixes": ckpt.module_prefixes(model), "recipe_hash": "ab" * 32,
            "rng": [ckpt.rng_state()]}


def test_roundtrip_with_weights_only(tmp_path, two_module_filter):
    model = two_module_filter()
    path = ckpt.save_atomic(payload(model, 3), tmp_path / "s" / "step_0000003.pt")
    raw = torch.load(path, weights_only=True)  # the plain torch call a user makes
    assert raw["step"] == 3 and torch.equal(raw["model"]["decoder.weight"], model.decoder.weight)
    assert raw["module_prefixes"] == {"image_encoder": "encoder", "segmentation_decoder": "decoder"}
    assert [p.name for p in (tmp_path / "s").iterdir()] == ["step_0000003.pt"]  # no temporary file left


def test_temporaries_of_killed_writers_are_deleted_at_the_next_save(tmp_path, two_module_filter):
    folder = tmp_path / "s"
    folder.mkdir()
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)
    writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])  # another writer at work
    try:
        (folder / f".step_0000006.pt.{dead}.tmp").write_bytes(b"partial")  # its writer was killed
        (folder / f".step_0000008.pt.{os.getpid()}.tmp").write_bytes(b"partial")  # a killed run of this process ID
        (folder / f".step_0000002.pt.{writer.pid}.tmp").write_bytes(b"partial")
        idle = folder / f".step_0000010.pt.{writer.pid}.tmp"  # the ID alive again, the file untouched for hours
        idle.write_bytes(b"partial")
        hours_ago = time.time() - 2 * 3600
        os.utime(idle, (hours_ago, hours_ago))
        ckpt.save_atomic(payload(two_module_filter(), 4), folder / ckpt.STEP_NAME.format(step=4))
        assert sorted(p.name for p in folder.iterdir()) == [f".step_0000002.pt.{writer.pid}.tmp", "step_0000004.pt"]
    finally:
        writer.kill()
        writer.wait()


def test_truncated_newest_is_skipped(tmp_path, two_module_filter):
    model, folder = two_module_filter(), tmp_path / "s"
    for step in (2, 4):
        ckpt.save_atomic(payload(model, step), folder / ckpt.STEP_NAME.format(step=step))
    newest = folder / ckpt.STEP_NAME.format(step=4)
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # cut short mid-write
    (folder / ".step_0000006.pt.123.tmp").write_bytes(b"partial")  # a temporary file of a killed writer
    seen = []
    found = ckpt.find_resumable(folder, log=seen.append)
    assert found["step"] == 2 and found["path"].endswith("step_0000002.pt")
    assert len(seen) == 1 and "step_0000004.pt: cannot read checkpoint" in seen[0]
    with pytest.raises(CheckpointError, match=rf"step_0000004.pt: cannot read checkpoint: cut short or corrupt "
                                              rf"\({newest.stat().st_size} bytes; "):
        ckpt.read_checkpoint(newest)
    with pytest.raises(CheckpointError, match=r": cannot read checkpoint \(IsADirectoryError: "):
        ckpt.read_checkpoint(folder)  # no file cut short
    recipe = folder / "recipe.yaml"
    recipe.write_text("seed: 0\nstages: []\n")
    with pytest.raises(CheckpointError, match=r"recipe.yaml: not a checkpoint: no file torch.save wrote \(it begins "
                                              r"with b'seed'; a recipe, or another file\?\)"):
        ckpt.read_checkpoint(recipe)


def test_weights_that_are_not_finite_are_a_corrupt_checkpoint_and_skipped(tmp_path, two_module_filter):
    model, folder = two_module_filter(), tmp_path / "s"
    ckpt.save_atomic(payload(model, 2), folder / ckpt.STEP_NAME.format(step=2))
    damaged = payload(model, 4)
    damaged["model"] = {**damaged["model"], "decoder.weight": damaged["model"]["decoder.weight"].clone()}
    damaged["model"]["decoder.weight"].view(-1)[1] = float("inf")  # as changed bytes of the file may decode
    newest = ckpt.save_atomic(damaged, folder / ckpt.STEP_NAME.format(step=4))
    with pytest.raises(CheckpointError, match=r"step_0000004.pt: corrupt checkpoint, 1 tensor\(s\) .*decoder.weight"):
        ckpt.read_checkpoint(newest)
    assert ckpt.find_resumable(folder, log=lambda _: None)["step"] == 2


def test_final_is_preferred_and_empty_folder_has_none(tmp_path, two_module_filter):
    model, folder = two_module_filter(), tmp_path / "s"
    assert ckpt.find_resumable(folder) is None
    ckpt.save_atomic(payload(model, 8), folder / ckpt.STEP_NAME.format(step=8))
    ckpt.save_atomic(payload(model, 10, complete=True), folder / ckpt.FINAL_NAME)
    assert ckpt.find_resumable(folder)["complete"] is True


def test_not_a_checkpoint(tmp_path):
    path = tmp_path / "x.pt"
    torch.save({"weights": torch.zeros(1)}, path)
    with pytest.raises(CheckpointError, match=r"x.pt: not a filterkit-checkpoint/1 file \(missing format"):
        ckpt.read_checkpoint(path)
    image = tmp_path / "frame.png"
    image.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    with pytest.raises(CheckpointError, match=r"frame.png: not a checkpoint: no file torch.save wrote") as error:
        ckpt.read_checkpoint(image)
    assert "weights_only" not in str(error.value)  # not torch's advice to load it unsafely


def test_prune_keeps_newest(tmp_path, two_module_filter):
    model, folder = two_module_filter(), tmp_path / "s"
    for step in (1, 2, 3, 4):
        ckpt.save_atomic(payload(model, step), folder / ckpt.STEP_NAME.format(step=step))
    ckpt.prune_step_checkpoints(folder, keep=2)
    assert [s for s, _ in ckpt.step_checkpoints(folder)] == [4, 3]


def test_mismatch_names_the_paper_modules(tmp_path, two_module_filter):
    path = ckpt.save_atomic(payload(two_module_filter(width=4), 1), tmp_path / "a.pt")
    other = two_module_filter(width=6)  # both modules change shape
    with pytest.raises(CheckpointError) as err:
        ckpt.load_weights(other, path)
    text = str(err.value)
    assert "mismatching paper modules: image_encoder, segmentation_decoder" in text
    assert "'encoder.0.weight' has shape (4, 3, 3, 3) in the checkpoint, (6, 3, 3, 3) here" in text
    same = two_module_filter(width=4)
    ckpt.load_weights(same, path)  # fits: loads


def test_mismatch_of_a_missing_module(tmp_path, two_module_filter):
    class WithDepth(two_module_filter):
        def __init__(self):
            super().__init__()
            self.depth = torch.nn.Conv2d(4, 1, 1)

        def paper_modules(self):
            return {**super().paper_modules(), "depth_decoder": self.depth}

    path = ckpt.save_atomic(payload(WithDepth(), 1), tmp_path / "a.pt")
    with pytest.raises(CheckpointError, match=r"mismatching paper modules: depth_decoder\n  depth_decoder: 3 "
                                              r"problem\(s\), e.g. present only in the checkpoint; 'depth.bias' not "
                                              r"in this model"):
        ckpt.load_weights(two_module_filter(), path)


def test_a_checkpoint_without_its_recipe_cannot_say_what_it_trained(tmp_path, two_module_filter):
    path = ckpt.save_atomic(payload(two_module_filter(), 1), tmp_path / "a.pt")
    with pytest.raises(CheckpointError, match=r"a.pt: stores no recipe, so which modules its stages trained"):
        ckpt.load_trained_modules(two_module_filter(), path)


def test_rng_state_roundtrip():
    state = ckpt.rng_state()
    first = (random.random(), float(np.random.rand()), float(torch.rand(1)))
    ckpt.set_rng_state(state)
    assert (random.random(), float(np.random.rand()), float(torch.rand(1))) == first


def test_rng_state_survives_weights_only(tmp_path):
    torch.save({"rng": ckpt.rng_state()}, tmp_path / "r.pt")
    state = torch.load(tmp_path / "r.pt", weights_only=True)["rng"]
    draws = float(torch.rand(1)), float(np.random.rand())
    ckpt.set_rng_state(state)
    assert (float(torch.rand(1)), float(np.random.rand())) == draws


@pytest.mark.parametrize("saved, index, restored", [
    (["mine"], 3, "mine"),  # the state of the GPU this process trains on, whichever its index
    (["gpu0", "gpu1", "gpu2"], 1, "gpu1"),  # a state of every GPU of the node: this process's
    (["gpu0", "gpu1"], 3, None),  # ... which holds none of a GPU it did not show
])
def test_cuda_rng_state_is_that_of_the_gpu_the_process_trains_on(monkeypatch, saved, index, restored):
    set_on = []
    monkeypatch.setattr(torch.cuda, "set_rng_state", lambda state, device: set_on.append((state, device)))
    ckpt.set_rng_state({**ckpt.rng_state(), "cuda": saved}, torch.device("cuda", index))
    assert set_on == ([(restored, torch.device("cuda", index))] if restored else [])
    ckpt.set_rng_state({**ckpt.rng_state(), "cuda": saved}, torch.device("cpu"))  # a run on the CPU uses none
    assert len(set_on) == (1 if restored else 0)
    monkeypatch.setattr(torch.cuda, "get_rng_state", lambda device: f"state of {device}")
    assert ckpt.rng_state(torch.device("cuda", index))["cuda"] == [f"state of cuda:{index}"]
    assert ckpt.rng_state(torch.device("cpu"))["cuda"] == []


def test_a_resumed_stage_keeps_adams_moments_and_takes_the_recipes_rates(two_module_filter):
    """A stage resumed after its recipe changed continues the checkpoint's optimisation with the recipe's learning
    rate and weight decay, at the schedule's position."""
    def stage(lr: float, weight_decay: float) -> StageSpec:
        return StageSpec(name="s", frames=[0], losses={"segmentation": 1.0}, trainable=["segmentation_decoder"],
                         optimizer={"lr": lr, "weight_decay": weight_decay}, batch_size=2, steps=10,
                         schedule={"name": "step", "step_size": 2, "gamma": 0.5})

    model = two_module_filter()
    optimizer = build_optimizer(list(model.parameters()), stage(1e-3, 0.0).optimizer)
    scheduler = build_scheduler(optimizer, stage(1e-3, 0.0))
    for _ in range(3):
        for p in model.parameters():
            p.grad = torch.ones_like(p)
        optimizer.step()
        scheduler.step()
    saved = {**payload(model, 3), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
             "path": "step_3.pt", "stage_index": 3}  # the stage's index before an earlier stage was dropped
    changed = stage(1e-4, 0.1)
    resumed = build_optimizer(list(model.parameters()), changed.optimizer)
    run = SimpleNamespace(recipe_hash="cd" * 32, recipe=SimpleNamespace(stages=[changed]))
    step = restore_stage(model, resumed, build_scheduler(resumed, changed), saved, run, 0)
    group = resumed.param_groups[0]
    assert step == 3 and group["lr"] == pytest.approx(1e-4 * 0.5) and group["weight_decay"] == 0.1
    first = next(iter(model.parameters()))
    assert torch.equal(resumed.state[first]["exp_avg"], optimizer.state[first]["exp_avg"])
    two_steps = changed.model_copy(update={"steps": 2})  # the recipe now ends the stage before the checkpoint
    shorter = SimpleNamespace(recipe_hash="cd" * 32, recipe=SimpleNamespace(stages=[two_steps]))
    with pytest.raises(RecipeError, match=r"stages.0.steps: is 2, but step_3.pt is at step 3: give at least 3 steps"):
        check_steps_left(shorter, 0, saved)
    check_steps_left(run, 0, saved)


def test_a_resumed_stream_continues_at_the_clips_its_steps_took_whatever_the_batch_now():
    counted = {"step": 150, "world_size": 2, "clips": 1000, "recipe": "stages:\n  - {name: a, batch_size: 8}\n"}
    assert clips_taken(counted, 0, world_size=2, per_rank=4) == 1000  # 100 steps of 8, then 50 of 4, as counted
    assert clips_taken(counted, 0, world_size=4, per_rank=2) == 500  # 2000 of the job's clips, over 4 processes
    assert clips_taken(counted, 0, world_size=1, per_rank=8) == 2000
    uncounted = {"step": 6, "world_size": 2, "recipe": "stages:\n  - {name: a, batch_size: 2}\n"
                                                       "  - {name: b, batch_size: 4}\n"}
    assert clips_taken(uncounted, 1, world_size=2, per_rank=4) == 12  # 6 steps at the batch of the recipe that wrote it
    assert clips_taken(uncounted, 0, world_size=2, per_rank=4) == 6
    assert clips_taken({"step": 6}, 1, world_size=1, per_rank=3) == 18
