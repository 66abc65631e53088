"""Checks before the first step: a loss term that can train nothing, a non-finite loss, the layout of a run."""

from __future__ import annotations

import json
import math
import pathlib
import re

import numpy as np
import pytest
import torch
from PIL import Image

from filterkit.data.synthetic import write_dataset
from filterkit.errors import DataError, FilterkitError, FrameSizeError, RecipeError
from filterkit.recipe.load import load_recipe
from filterkit.train import objectives
from filterkit.train.checkpoint import save_atomic
from filterkit.train.engine import build_model, train
from filterkit.train.loop import run_stage
from filterkit.train.start_checks import check_stages


def first_stage(recipe_path):
    return load_recipe(recipe_path).stages[0]


def test_freezing_what_a_term_needs_is_an_error_at_start(tiny_recipe, tmp_path):
    base = first_stage(tiny_recipe("base.yaml"))
    if "photometric" not in base.losses:
        pytest.skip("the tiny recipe's first stage has no photometric term")
    path = tiny_recipe(stages=[{"name": base.name, "trainable": ["segmentation_decoder"]}])
    with pytest.raises(RecipeError) as err:
        train(load_recipe(path), path, stage=1)
    text = str(err.value)
    # at the line of the term, in the recipe it comes from
    assert re.search(r"recipes/synthetic/\w+\.yaml:\d+: stages\.0\.losses\.photometric: reaches only frozen modules \(",
                     text)
    assert "depth_decoder" in text and "make one of them trainable in stages.0.trainable" in text
    assert "stages.0.losses.segmentation" not in text  # segmentation reaches the trainable decoder
    assert not (tmp_path / "out" / base.name).exists()  # nothing was trained or written



def test_a_later_stage_that_would_train_nothing_is_found_before_the_first_stage_trains(tiny_recipe, tmp_path):
    path = tiny_recipe(stages=[{"name": "ego_filter", "trainable": ["segmentation_decoder"]}])
    with pytest.raises(RecipeError, match=r"\.yaml:\d+: stages\.2\.losses\.ego_photometric: reaches only frozen "
                                          r"modules \(\w+"):
        train(load_recipe(path), path)
    assert not (tmp_path / "out").exists()
    from filterkit.commands.recipe import check  # the same, without training

    with pytest.raises(RecipeError, match=r"stages\.2\.losses\.ego_photometric: reaches only frozen modules"):
        check(path)


def test_frames_too_small_for_a_plugin_are_an_error_naming_the_size_before_training(tiny_recipe, tmp_path):
    path = tiny_recipe(data={"dataset": {"name": "synthetic", "args": {
        "size": [8, 8], "sequences": {"train": 2, "val": 1, "test": 0}, "frames_per_sequence": 12}}})
    with pytest.raises(FilterkitError, match=r"^stages\.0: the stage does not run on its clips of 8x8 frames, a "
                                             r"state grid of 1x1 cells: RuntimeError: .* \(larger frames: the "
                                             r"dataset's size, data.dataset.args.size for filterkit's\)$"):
        train(load_recipe(path), path)
    assert not (tmp_path / "out").exists()
    real = objectives.TERMS["segmentation"]  # on frames of a usual size, a defect is raised as it is

    def defect(r):
        raise KeyError("logits_ego")

    def limit(r):
        raise FrameSizeError("flow_head lite_raft: a 4x8 grid is too small for corr_levels=4")

    try:
        objectives.TERMS["segmentation"] = defect
        with pytest.raises(KeyError, match="logits_ego"):
            train(load_recipe(tiny_recipe("usual.yaml")), tiny_recipe("usual.yaml"))
        objectives.TERMS["segmentation"] = limit  # a plugin's own limit on the size is said at the stage
        with pytest.raises(FilterkitError, match=r"^stages\.0: the stage does not run on its clips of \d+x\d+ "
                                                 r"frames, .*: FrameSizeError: flow_head lite_raft: a 4x8 grid is too "
                                                 r"small for corr_levels=4 \(larger frames"):
            train(load_recipe(tiny_recipe("usual.yaml")), tiny_recipe("usual.yaml"))
    finally:
        objectives.TERMS["segmentation"] = real


def test_the_checks_before_training_leave_the_model_and_the_random_streams_as_they_were(tiny_recipe, tmp_path):
    from filterkit.train.distributed import Distributed
    from filterkit.train.run import Run

    path = tiny_recipe(data={"dataset": {"name": "synthetic", "args": {
        "size": [160, 320], "sequences": {"train": 2, "val": 1, "test": 0}, "frames_per_sequence": 12}}})
    recipe = load_recipe(path)
    model = build_model(recipe, torch.device("cpu"))
    weights = {k: v.clone() for k, v in model.state_dict().items()}  # BatchNorm's statistics too
    rng = torch.get_rng_state()
    seen = []
    real = objectives.StageObjective.forward

    def noting_the_size(self, clip):
        seen.append(tuple(clip.images.shape[-2:]))
        return real(self, clip)

    objectives.StageObjective.forward = noting_the_size
    run, indices = Run(recipe, "", "", tmp_path / "out", Distributed()), list(range(len(recipe.stages)))
    try:
        assert check_stages(run, model, indices) == []
        # recipe check on a CPU leaves out frames of more pixels than it allows, with a note
        notes = check_stages(run, model, indices, max_pixels=128 * 256)
    finally:
        objectives.StageObjective.forward = real
    assert seen == [(160, 320)] * len(recipe.stages)  # each stage's first clip, as it is
    assert notes[0] == (f"stage 1 '{recipe.stages[0].name}': its objective is not run on frames of 160x320 on the "
                        "cpu (training runs it on its device before stage 1)") and len(notes) == len(indices)
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in weights.items())
    assert torch.equal(rng, torch.get_rng_state())


def test_a_later_stages_mistake_is_found_before_the_first_stage_trains(tiny_recipe, tmp_path):
    stages = load_recipe(tiny_recipe("base.yaml")).stages
    path = tiny_recipe(stages=[{"name": stages[-1].name, "frames": [-1, 0, 1]}])
    with pytest.raises(RecipeError, match=rf"stages.{len(stages) - 1}.frames: .* run\(s\) the causal filter"):
        train(load_recipe(path), path)
    assert not (tmp_path / "out").exists()  # a recipe that cannot train leaves no output behind


def test_a_teacher_of_ground_truth_on_data_without_it_is_found_before_the_first_stage_trains(tiny_recipe, tmp_path):
    """A video of one's own has no ground-truth flow: stage 2's ``ground_truth`` teacher is refused at its field."""
    frames = tmp_path / "video"
    frames.mkdir()
    for i in range(8):
        Image.fromarray(np.full((64, 128, 3), 20 * i, np.uint8)).save(frames / f"frame_{i}.png")
    data = {"dataset": {"name": "frames", "args": {"path": str(frames), "intrinsics": [141.0, 141.0, 63.5, 31.5]}},
            "train_split": "train", "val_split": "train"}
    path = tiny_recipe(data=data)
    index = next(i for i, s in enumerate(load_recipe(path).stages) if s.flow_teacher is not None)
    with pytest.raises(RecipeError, match=rf"\.yaml:\d+: stages.{index}.flow_teacher: flow teacher ground_truth \(flow\) "
                                          r"needs clips with ground-truth flow; this dataset gives none"):
        train(load_recipe(path), path)
    assert not (tmp_path / "out" / load_recipe(path).stages[0].name).exists()  # found before stage 1 trained


def test_a_broken_validation_file_is_found_before_the_first_stage_trains(tiny_recipe, tmp_path):
    root = tmp_path / "scenes"
    for seed in (0, 1000000):  # one training and one validation sequence, as filterkit synth writes them
        write_dataset(root, sequences=1, frames=8, size=(64, 128), seed=seed)
    broken = root / "1000000" / "depth" / "000001.npy"
    broken.write_bytes(b"")  # what a full disk leaves
    path = tiny_recipe(data={"dataset": {"name": "synthetic", "args": {"root": str(root), "size": [64, 128]}}})
    stages = load_recipe(path).stages
    with pytest.raises(DataError, match=rf"stage 1 '{stages[0].name}': its validation data \(data.val_split 'val', "
                                        rf"frames .*\): {broken}: missing or not a readable .npy file"):
        train(load_recipe(path), path)
    assert not (tmp_path / "out" / stages[0].name).exists()


def test_a_clip_longer_than_the_sequences_names_the_stage(tiny_recipe):
    first = first_stage(tiny_recipe("base.yaml"))
    path = tiny_recipe(stages=[{"name": first.name, "frames": [-60, 0]}])
    with pytest.raises(DataError, match=rf"stage 1 '{first.name}' \(stages.0: frames \[-60, 0\], batch_size \d+\) "
                                        r"on data.train_split 'train' of data.dataset 'synthetic': offsets \[-60, 0\] "
                                        r"span more frames than"):
        train(load_recipe(path), path, stage=1)
    later = tiny_recipe("later.yaml", stages=[{"name": "residual_flow", "frames": [-60, 0]}])  # its teacher's check
    with pytest.raises(DataError, match=r"stage 2 'residual_flow' \(stages.1: frames \[-60, 0\], batch_size \d+\) "
                                        r"on data.train_split 'train' of data.dataset 'synthetic': offsets \[-60, 0\] "
                                        r"span more frames than"):
        train(load_recipe(later), later)


def test_a_term_the_model_cannot_compute_is_an_error_at_start(tiny_recipe, make_run):
    per_frame = load_recipe(tiny_recipe("per_frame.yaml", model={"predict": [], "fusion": {"name": "replace"}}))
    index = next(i for i, s in enumerate(per_frame.stages) if "temporal_consistency" in s.losses)
    with pytest.raises(RecipeError, match=rf"stages.{index}.losses.temporal_consistency: needs the propagated "
                                          r"segmentation \(StepOutputs.logits_propagated\), which this filter does "
                                          r"not compute \(see model.predict\)"):
        run_stage(make_run(per_frame), build_model(per_frame, torch.device("cpu")), index)


def test_nonfinite_loss_stops_with_step_stage_and_terms(tiny_recipe, monkeypatch):
    path = tiny_recipe()
    stage = first_stage(path)
    real = objectives.TERMS["segmentation"]
    monkeypatch.setitem(objectives.TERMS, "segmentation", lambda r: real(r) * math.nan)
    with pytest.raises(FilterkitError, match=rf"stage 1 '{stage.name}', step 1: the loss is not finite "
                                             r"\(.*segmentation=nan.*\); set stages.0.on_nonfinite: skip"):
        train(load_recipe(path), path, stage=1)


def test_nonfinite_loss_skipped_and_counted(tiny_recipe, monkeypatch):
    path = tiny_recipe(steps=3)
    stage = first_stage(path)
    path = tiny_recipe("skip.yaml", steps=3, stages=[{"name": stage.name, "on_nonfinite": "skip"}])
    real, calls = objectives.TERMS["segmentation"], []

    def nan_on_second_step(r):
        calls.append(1)
        value = real(r)
        # calls 1 and 2 trace the gradient paths (the checks before the first stage, the stage's start), call 4 is
        # step 2
        return value * math.nan if len(calls) == 4 else value

    monkeypatch.setitem(objectives.TERMS, "segmentation", nan_on_second_step)
    result = train(load_recipe(path), path, stage=1)
    assert result["stages"][stage.name]["skipped"] == 1
    out = pathlib.Path(result["final_checkpoint"]).parents[1]
    logged = {r["step"]: r for r in map(json.loads, (out / "metrics.jsonl").read_text().splitlines())}
    assert math.isnan(logged[2]["loss"]) and logged[2]["samples_per_s"] > 0  # a window of skipped steps only
    assert math.isfinite(logged[3]["loss"])
    final = torch.load(result["final_checkpoint"], weights_only=True)
    assert final["step"] == 3 and final["skipped"] == 1 and all(torch.isfinite(v).all() for v in
                                                                 final["model"].values() if v.is_floating_point())
    # resumed after the skip, the run goes on counting it
    folder = pathlib.Path(result["final_checkpoint"]).parent
    save_atomic({**final, "step": 2, "complete": False}, folder / "step_0000002.pt")
    (folder / "final.pt").unlink()
    resumed = train(load_recipe(path), path, stage=1, resume=True)
    assert resumed["stages"][stage.name]["skipped"] == 1
    summary = resumed["stages"][stage.name]  # the time of both runs
    assert summary["wall_s"] == pytest.approx(final["wall_s"] + summary["run_wall_s"], rel=0.05)
    (folder / "summary.json").write_text('{"stage": "cut sh')  # a kill mid-write of an older version
    again = train(load_recipe(path), path, stage=1, resume=True)  # validates final.pt and writes the summary again
    assert again["stages"][stage.name]["start_step"] == 3 and again["stages"][stage.name]["skipped"] == 1
    assert json.loads((folder / "summary.json").read_text())["stage"] == stage.name


def test_a_weighted_term_that_stays_zero_is_reported_when_its_stage_ends(tiny_recipe, monkeypatch, capsys):
    """Unlabelled data: the segmentation term is 0 at every step; the stage says it trained nothing."""
    path = tiny_recipe(steps=2)
    stage = first_stage(path)
    real = objectives.TERMS["segmentation"]
    monkeypatch.setitem(objectives.TERMS, "segmentation", lambda r: real(r) * 0.0)  # as on clips without labels
    train(load_recipe(path), path, stage=1)
    out = capsys.readouterr().out + capsys.readouterr().err
    assert (f"stage 1 '{stage.name}': stages.0.losses.segmentation (weight 1) was 0 at every step, so it trained "
            "nothing: no clip held a labelled frame") in out
    assert "losses.photometric" not in out


def test_a_validation_split_that_cannot_be_built_is_an_error_before_the_first_stage_trains(tiny_recipe, tmp_path,
                                                                                           make_run, capsys):
    root = tmp_path / "scenes"
    write_dataset(root, sequences=1, frames=8, size=(64, 128), seed=0)  # training sequences only
    data = {"dataset": {"name": "synthetic", "args": {"root": str(root), "size": [64, 128]}}}
    recipe = load_recipe(tiny_recipe(data=data))
    with pytest.raises(DataError) as refused:
        check_stages(make_run(recipe), build_model(recipe, torch.device("cpu")), [0])
    assert re.match(rf"stage 1 '{recipe.stages[0].name}': its validation data \(data.val_split 'val', frames "
                    r"\[.+\]\): .+; data.val_split: null trains without validation$", str(refused.value))
    path = tiny_recipe(data={**data, "val_split": None}, steps=1)
    stage = load_recipe(path).stages[0].name
    train(load_recipe(path), path, stage=1)
    assert json.loads((tmp_path / "out" / stage / "summary.json").read_text())["validation"] == {}


def _video_folder(root, frames, size=(64, 128)):
    root.mkdir()
    for i in range(frames):
        Image.fromarray(np.full((*size, 3), 20 * i, np.uint8)).save(root / f"frame_{i}.png")
    return {"dataset": {"name": "frames", "args": {"path": str(root), "intrinsics": [141.0, 141.0, 63.5, 31.5],
                                                   "size": None}},
            "train_split": "train", "val_split": "train"}


def test_a_video_too_short_for_a_later_stage_is_found_before_the_first_stage_trains(tiny_recipe, tmp_path):
    eight = [{"name": "residual_flow", "flow_teacher": {"name": "opencv_dis"}},  # a video has no true flow
             {"name": "ego_filter", "frames": list(range(-7, 1))}]
    path = tiny_recipe(data=_video_folder(tmp_path / "video", 7), stages=eight)
    stages = load_recipe(path).stages
    with pytest.raises(DataError, match=r"stage 3 'ego_filter' \(stages.2: frames \[-7, .*\) on data.train_split "
                                        r"'train' of data.dataset 'frames': a clip with offsets .* spans 8 frames, "
                                        r"more than the 7 frames of "):
        train(load_recipe(path), path)
    assert not (tmp_path / "out" / stages[0].name).exists()
    path = tiny_recipe("eight.yaml", data=_video_folder(tmp_path / "eight", 8), stages=eight)  # one clip of 8
    with pytest.raises(DataError, match=r"stage 3 .*: the training data has 1 clips, 1 per process: fewer than the 2 "
                                        r"clips of one batch per process"):
        train(load_recipe(path), path)


def test_frames_of_a_size_the_filter_cannot_run_on_are_found_before_the_first_stage_trains(tiny_recipe, tmp_path):
    path = tiny_recipe(data=_video_folder(tmp_path / "video", 8, size=(50, 100)))
    with pytest.raises(DataError, match=r"stage 1 .*: frames of 50x100: the filter runs on frames whose height and "
                                        r"width are positive multiples of its stride 8, e\.g\. 48x96 \(sequence .*\): "
                                        r"resize them"):
        train(load_recipe(path), path)
    assert not (tmp_path / "out" / load_recipe(path).stages[0].name).exists()


def test_labels_beyond_the_models_classes_are_refused_before_the_first_step(tiny_recipe, tmp_path):
    path = tiny_recipe(model={"num_classes": 5})  # the synthetic scenes are labelled with all 19 train ids
    recipe = load_recipe(path)
    with pytest.raises(DataError, match=r"the labels of .* hold class ids \[5, .*outside the \[0, 5\) of "
                                        r"model.num_classes \(255 is ignored\)"):
        train(recipe, path, stage=1)
    assert not (tmp_path / "out" / recipe.stages[0].name / "final.pt").exists()


def test_a_clip_broken_beyond_the_first_is_an_error_at_its_step_that_says_how_to_go_on(tiny_recipe, tmp_path):
    data = _video_folder(tmp_path / "video", 12)
    (tmp_path / "video" / "frame_9.png").write_bytes(b"not a png")  # in no stage's first clip
    path = tiny_recipe(data=data, steps=12, stages=[{"name": "residual_flow", "flow_teacher": {"name": "opencv_dis"}}])
    stage = first_stage(path)
    with pytest.raises(DataError) as error:  # 12 steps of 2 clips read every clip of the 8 anchors
        train(load_recipe(path), path, stage=1)
    text = str(error.value)
    assert re.match(rf"stage 1 '{stage.name}' \(stages.0: frames .*\) on data.train_split 'train' of data.dataset "
                    r"'frames': clip \d+: cannot decode image \(corrupt or not an image\): .*frame_9.png\n"
                    r"\(`filterkit train RECIPE --resume` goes on from the stage's last checkpoint in .* once the data "
                    r"are fixed; "
                    r"`filterkit recipe check --all-data RECIPE` reads every clip\)$", text), text
