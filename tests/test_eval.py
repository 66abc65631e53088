"""``filterkit eval`` on a tiny synthetic split: the results match the meters run by hand, and the files exist."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml
from PIL import Image
from tiny_checkpoints import PER_FRAME, one_thread, save_checkpoint, write_recipe

from filterkit.api import load_model
from filterkit.arguments import add_eval_arguments
from filterkit.data.sample import collate_clips
from filterkit.errors import DataError, FilterkitError, RecipeError
from filterkit.eval import SUMMARY_COLUMNS, evaluate, model_names
from filterkit.eval.run import _file_part
from filterkit.eval.report import add_shared_class_tc, shared_class_tc, shared_classes
from filterkit.eval.flows import SequenceFlows, moving_pixels, tc_teacher
from filterkit.eval.meters import ModelMeters
from filterkit.eval.run import main
from filterkit.geometry import backward_warp
from filterkit.metrics import DepthMetrics, MeanIoU, RelativePoseError, TemporalConsistency, relative_poses
from filterkit.recipe import load_recipe
from filterkit.registry import build
from filterkit.train.data import build_dataset


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    with one_thread():
        yield


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    recipe = write_recipe(root)
    filter_ckpt = save_checkpoint(recipe, root / "filter.pt", seed=1)
    per_frame_ckpt = save_checkpoint(write_recipe(root, "per_frame", model=PER_FRAME), root / "per_frame.pt", seed=2)
    results = evaluate(recipe, [filter_ckpt, per_frame_ckpt], names=["mcds", "per-frame"], out=root / "out",
                       device="cpu", progress=False, log=lambda _: None)
    return {"root": root, "recipe": recipe, "filter": filter_ckpt, "results": results}


def by_hand(recipe_path, checkpoint, depth_range=(0.1, 100.0)):
    """The eval loop written out: the filter online over each validation sequence, the meters fed frame by frame."""
    recipe = load_recipe(recipe_path)
    model, _, _ = load_model(checkpoint, "cpu")
    teacher = build("flow_teachers", "ground_truth", {"kind": "flow"})
    dataset = build_dataset(recipe.data, "val", recipe.eval.frames, 0, augment=False)
    miou, tc, depth, poses = MeanIoU(19), TemporalConsistency(19), DepthMetrics(*depth_range), RelativePoseError()
    with torch.no_grad():
        for i in range(len(dataset)):
            clip = collate_clips([dataset[i]])
            out, state = model.init(clip.images[:, 0], clip.K)
            preds, predicted = [out.logits.argmax(1)], []
            for t in range(1, clip.images.shape[1]):
                depth.update(model.estimate_depth(state.scene, state.features, (1,)).depth[1], clip.depth[:, t - 1])
                out, state = model.step(clip.images[:, t], clip.K, state)
                preds.append(out.logits.argmax(1))
                predicted.append(out.pose)
                flow = teacher(clip.images[:, t - 1], clip.images[:, t], clip=clip, pair=(t - 1, t))
                tc.update(preds[-2], preds[-1], flow)
            depth.update(model.estimate_depth(state.scene, state.features, (1,)).depth[1], clip.depth[:, -1])
            for t, pred in enumerate(preds):
                miou.update(pred, clip.labels[:, t])
            poses.update(torch.stack(predicted, 1), relative_poses(clip.poses))
    return miou.compute(), tc.compute(), depth.compute(), poses.compute()


def test_results_match_the_meters_run_by_hand(evaluated):
    miou, tc, depth, poses = by_hand(evaluated["recipe"], evaluated["filter"])
    ours = evaluated["results"]["models"]["mcds"]
    assert ours["segmentation"]["miou"] == pytest.approx(miou["miou"])
    assert ours["temporal_consistency"]["tc"] == pytest.approx(tc["tc"])
    assert ours["temporal_consistency"]["pairs"] == tc["pairs"] == 2 * 3
    assert ours["depth"]["abs_rel"] == pytest.approx(depth["abs_rel"])
    assert ours["ego_motion"]["t_err"] == pytest.approx(poses["t_err"])
    assert ours["summary"]["mIoU"] == pytest.approx(miou["miou"])
    assert list(ours["summary"]) == list(SUMMARY_COLUMNS)


def test_every_row_scores_depth_in_the_evaluation_range(evaluated, tmp_path):
    recipe = write_recipe(tmp_path, eval={"frames": [0, 1, 2, 3], "panels": 0, "depth_range": [0.5, 20.0]})
    results = evaluate(recipe, [evaluated["filter"]], out=tmp_path / "out", device="cpu", progress=False,
                       log=lambda _: None, layout_frames=4)
    near = results["models"]["filter"]["depth"]
    assert near["abs_rel"] == pytest.approx(by_hand(recipe, evaluated["filter"], (0.5, 20.0))[2]["abs_rel"])
    assert near["abs_rel"] != pytest.approx(evaluated["results"]["models"]["mcds"]["depth"]["abs_rel"])
    constant = results["references"]["constant depth"]["depth"]
    assert constant["abs_rel"] != pytest.approx(evaluated["results"]["references"]["constant depth"]["depth"]["abs_rel"])
    with pytest.raises(RecipeError, match="min < max"):
        load_recipe(write_recipe(tmp_path, "reversed", eval={"depth_range": [20.0, 0.5]}))


def test_shared_class_tc_averages_the_classes_every_model_scores(evaluated):
    models = evaluated["results"]["models"]
    per_class = [m["temporal_consistency"]["tc_per_class"] for m in models.values()]
    shared = [c for c in per_class[0] if all(tc[c] is not None for tc in per_class)]
    for model, tc in zip(models.values(), per_class):  # the tiny untrained models may share no class
        expected = sum(tc[c] for c in shared) / len(shared) if shared else None
        assert model["summary"]["shared-class TC"] == pytest.approx(expected)
    alone = {"a": {"temporal_consistency": {"tc_per_class": {"road": 0.9, "bicycle": 0.0, "sky": 0.6}}},
             "b": {"temporal_consistency": {"tc_per_class": {"road": 0.7, "bicycle": None, "sky": 0.9}}}}
    add_shared_class_tc(alone)  # b never predicts bicycle: its TC leaves b's mean, and a's shared mean too
    assert [alone[k]["temporal_consistency"]["tc_shared_classes"] for k in "ab"] == pytest.approx([0.75, 0.8])
    apart = {"a": {"temporal_consistency": {"tc_per_class": {"road": 0.9, "sky": None}}},
             "b": {"temporal_consistency": {"tc_per_class": {"road": None, "sky": 0.9}}}}
    add_shared_class_tc(apart)
    assert [apart[k]["temporal_consistency"]["tc_shared_classes"] for k in "ab"] == [None, None]


def test_segmented_class_tc_leaves_out_classes_a_model_does_not_segment():
    def model(tc: dict, iou: dict) -> dict:
        return {"temporal_consistency": {"tc_per_class": tc}, "segmentation": {"iou": iou}}

    models = {"a": model({"road": 0.9, "rider": 0.0, "sky": 0.6}, {"road": 0.9, "rider": 0.0, "sky": 0.7}),
              "b": model({"road": 0.7, "rider": 0.3, "sky": 0.8}, {"road": 0.8, "rider": 0.01, "sky": 0.049}),
              "no TC": {"segmentation": {"iou": {"road": 0.0}}}}  # not compared
    assert shared_classes(models) == ["road", "rider", "sky"]
    assert shared_classes(models, min_iou=0.01) == ["road", "sky"]  # a does not segment riders
    assert shared_classes(models, min_iou=0.05) == ["road"]  # nor b the sky, at 0.049
    assert shared_classes(models, min_iou=0.0) == ["road", "rider", "sky"]
    assert shared_class_tc(models) == pytest.approx({"a": 0.5, "b": 0.6})
    assert shared_class_tc(models, min_iou=0.05) == pytest.approx({"a": 0.9, "b": 0.7})
    assert shared_class_tc(models, min_iou=0.95) == {"a": None, "b": None}


def test_every_model_and_reference_is_reported(evaluated):
    results = evaluated["results"]
    assert (results["sequences"], results["frames"]) == (2, 8)
    mcds, per_frame = results["models"]["mcds"], results["models"]["per-frame"]
    assert {"segmentation", "temporal_consistency", "depth", "ego_motion", "residual_flow"} <= set(mcds)
    assert "residual_flow" not in per_frame and "depth" in per_frame  # the per-frame model keeps its depth head
    assert set(results["references"]) == {"layout prior", "constant depth", "identity rotation, mean forward motion",
                                          "zero residual flow (mcds)"}
    flow = mcds["residual_flow"]
    assert results["references"]["zero residual flow (mcds)"]["residual_flow"] == flow["zero"]
    # the untrained filter's ego warp leaves the static scene misaligned too; the object motion alone is (almost) 0
    # off the movers, so the residual flow's error against it there is its own length
    assert flow["zero"]["epe_static"] > 0.01 and flow["zero"]["moving_pixels"] == flow["moving_pixels"] > 0
    # the misalignment is scored only where it is defined (the point of x_{t-1} in view and warped into the image),
    # the object motion where the point is in view
    assert flow["moving_pixels"] <= flow["object_motion"]["moving_pixels"]
    assert flow["static_pixels"] < flow["object_motion"]["static_pixels"]
    recipe = load_recipe(evaluated["recipe"])
    dataset = build_dataset(recipe.data, "val", recipe.eval.frames, 0, augment=False)
    teacher = build("flow_teachers", "ground_truth", {"kind": "flow"})
    in_view = 0
    for i in range(len(dataset)):
        clip = collate_clips([dataset[i]])
        for t in range(1, clip.images.shape[1]):
            true = teacher(clip.images[:, t - 1], clip.images[:, t], clip=clip, pair=(t - 1, t))
            in_view += int(backward_warp(true, true)[1].sum())
    assert flow["object_motion"]["moving_pixels"] + flow["object_motion"]["static_pixels"] == in_view


def test_the_object_motion_is_scored_where_the_pixels_source_is_in_view():
    """A 1x4 frame whose scene moved 1 px to the right: pixel 0 came from outside, where no motion is true."""
    true = torch.zeros(1, 2, 1, 4)
    true[:, 0] = -1.0
    meters = ModelMeters(num_classes=2, min_depth=0.1, max_depth=80.0)
    flows = SequenceFlows([None, None], [None, None], [None, true], [None, torch.zeros_like(true)],
                          [None, torch.zeros(1, 1, 1, 4, dtype=torch.bool)])
    out = SimpleNamespace(residual_flow=torch.zeros_like(true), ego_warped=torch.zeros(1, 3, 1, 4),
                          warp_depth=torch.full((1, 1, 1, 4), 10.0), pose=torch.eye(4)[None])
    meters._flow(out, flows, 1, None, torch.eye(3)[None])
    assert meters.object_motion.compute()["static_pixels"] == 3


def test_files_are_written(evaluated):
    out = evaluated["root"] / "out"
    written = json.loads((out / "results.json").read_text())
    assert written["models"]["mcds"]["segmentation"]["miou"] == pytest.approx(
        evaluated["results"]["models"]["mcds"]["segmentation"]["miou"])
    table = (out / "results.md").read_text()
    assert "| mcds |" in table and "| *layout prior* |" in table and "## Per class" in table
    panels = sorted(p.name for p in (out / "panels").iterdir())
    assert len(panels) == 3 and sum("_vs_per-frame" in p for p in panels) == 1  # stages x2, one comparison


def test_tc_with_the_residual_flow_teacher_is_refused(evaluated, tmp_path):
    recipe = yaml.safe_load(evaluated["recipe"].read_text())
    recipe["eval"]["flow_teacher"] = {"name": "ground_truth", "args": {"kind": "residual_flow"}}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(recipe))
    with pytest.raises(RecipeError, match=rf"^{re.escape(str(path))}:\d+: eval.flow_teacher.args.kind: .*kind: flow"):
        evaluate(path, [evaluated["filter"]], out=tmp_path, device="cpu", progress=False, log=lambda _: None)


def test_tc_with_ground_truth_the_data_lack_is_refused_at_its_field(evaluated):
    recipe = load_recipe(evaluated["recipe"])
    clip = collate_clips([build_dataset(recipe.data, "val", recipe.eval.frames, 0, augment=False)[0]])
    spec = SimpleNamespace(name="ground_truth", args={"kind": "flow"})
    assert tc_teacher(spec, clip)[1] == "ground_truth"
    with pytest.raises(RecipeError, match=r"eval.flow_teacher: flow teacher ground_truth \(flow\) needs clips with "
                                          r"ground-truth flow; this dataset gives none \(use opencv_dis or raft\)"):
        tc_teacher(spec, dataclasses.replace(clip, flow=None))  # a video of one's own
    for given, field in ((spec, "eval.flow_teacher"), (None, "eval.tc_occlusion_mask")):
        with pytest.raises(RecipeError, match=rf"{field}: the occlusion mask's forward-backward check needs the flow "
                                              r"of each direction estimated on its own; the ground_truth teacher .*"
                                              r"set eval.flow_teacher to opencv_dis or raft"):
            tc_teacher(given, clip, occlusion_mask=True)
    dis = SimpleNamespace(name="opencv_dis", args={})
    assert tc_teacher(dis, clip, occlusion_mask=True)[1] == "opencv_dis"


def test_labels_on_the_first_frame_only_are_noted(evaluated, tmp_path):
    """A video labelled at its first frame: the filter has no history there, so mIoU scores no filtering."""
    frames, labels = tmp_path / "video", tmp_path / "labels"
    frames.mkdir(), labels.mkdir()
    for i in range(4):
        Image.fromarray(np.full((64, 128, 3), 40 * i, np.uint8)).save(frames / f"frame_{i}.png")
    Image.fromarray(np.zeros((64, 128), np.uint8)).save(labels / "frame_0.png")
    data = {"dataset": {"name": "frames", "args": {"path": str(frames), "labels": str(labels),
                                                    "intrinsics": [141.0, 141.0, 63.5, 31.5]}},
            "train_split": "train", "val_split": "train"}
    recipe = write_recipe(tmp_path, "video", data=data, eval={"split": "train", "frames": [0, 1, 2, 3], "panels": 0,
                                                              "flow_teacher": {"name": "opencv_dis"}})
    notes = []
    evaluate(recipe, [evaluated["filter"]], out=tmp_path / "out", device="cpu", progress=False, log=notes.append)
    assert any("the labelled frame is the first of its sequence (eval.frames [0, 1, 2, 3])" in n for n in notes)
    assert not any("first of its sequence" in n for n in evaluated_notes(evaluated, tmp_path))
    # the tiny checkpoints are of no stage's training: their update gate and residual flow decoder are said to be
    # as initialised, since each is loaded with its own recipe
    assert (f"eval: {evaluated['filter']}: no stage up to 'random' trained the filter's feature_fusion, "
            "residual_flow_decoder, which are evaluated as initialised (--model-recipes gives the recipe of the model "
            "it is, e.g. the per-frame one)") in notes


def test_tc_on_the_sequences_a_list_names(evaluated, tmp_path):
    """As the paper scores TC, on a list of snippets (ETC's file names), and mIoU on every sequence."""
    recipe = load_recipe(evaluated["recipe"])
    dataset = build_dataset(recipe.data, "val", recipe.eval.frames, 0, augment=False)
    listed = dataset[0].sequence
    names = tmp_path / "tc.lst"
    names.write_text(f"# the snippets TC is scored on\n{listed}_leftImg8bit.txt\n\nnot_a_sequence\n")
    first_only = evaluate(evaluated["recipe"], [evaluated["filter"]], out=tmp_path / "first", device="cpu",
                          progress=False, log=lambda _: None, max_sequences=1, layout_frames=2)
    listed_path = write_recipe(tmp_path, "listed",
                               eval={"frames": [0, 1, 2, 3], "panels": 0, "tc_sequences": str(names)})
    notes = []
    results = evaluate(listed_path, [evaluated["filter"]], out=tmp_path / "listed", device="cpu", progress=False,
                       log=notes.append, layout_frames=2)
    scores, full = results["models"]["filter"], evaluated["results"]["models"]["mcds"]
    assert results["sequences"] == len(dataset) == 2 and results["protocol"]["tc_sequences"] == 1
    assert scores["temporal_consistency"]["pairs"] == 3
    assert scores["temporal_consistency"]["tc"] == first_only["models"]["filter"]["temporal_consistency"]["tc"]
    assert scores["segmentation"]["miou"] == full["segmentation"]["miou"]  # still over both sequences
    assert any("1 of the 2 sequences of eval.tc_sequences" in n and "not_a_sequence" in n for n in notes)
    assert "TC on 1 of them" in (tmp_path / "listed" / "results.md").read_text()


def test_a_tc_list_that_names_nothing_is_refused(evaluated, tmp_path):
    empty = tmp_path / "empty.lst"
    empty.write_text("# nothing\n")
    for path, message in ((empty, "names no sequence"), (tmp_path / "missing.lst", "cannot read")):
        recipe = write_recipe(tmp_path, "bad", eval={"frames": [0, 1, 2, 3], "tc_sequences": str(path)})
        with pytest.raises(DataError, match=rf"eval.tc_sequences: .*{message}"):
            evaluate(recipe, [evaluated["filter"]], out=tmp_path / "out", device="cpu", progress=False,
                     log=lambda _: None)


def evaluated_notes(evaluated, tmp_path) -> list[str]:
    notes = []
    evaluate(evaluated["recipe"], [evaluated["filter"]], out=tmp_path / "again", device="cpu", progress=False,
             log=notes.append, layout_frames=2)
    return notes


def test_the_moving_pixels_of_a_step_are_those_that_moved_since_the_frame_before():
    # a one-pixel agent at column 1 of frame 0 moves to column 2 of frame 1 and stops there
    moving = torch.zeros(1, 2, 1, 1, 4, dtype=torch.bool)
    moving[0, 0, 0, 0, 1] = True  # frame 0: the agent moves on to the next frame; frame 1: nothing moves on
    flow_to_previous = torch.zeros(1, 2, 1, 4)
    flow_to_previous[0, 0, 0, 2] = -1.0  # column 2 of frame 1 came from column 1 of frame 0
    mask = moving_pixels(SimpleNamespace(moving=moving), 1, flow_to_previous)
    # the agent's new pixel, and the static background it uncovered at column 1 (flow zero, so it reads the agent)
    assert mask[0, 0, 0].tolist() == [False, True, True, False]


def test_a_flow_only_model_is_scored_where_the_true_flow_has_a_source():
    # the true flow of frame t into t-1 is 2 px to the left everywhere: column 0's point was not in view
    target = torch.zeros(1, 2, 1, 4)
    target[:, 0] = -2.0
    flows = SequenceFlows(gt_flow=[None, target], gt_moving=[None, torch.zeros(1, 1, 1, 4, dtype=torch.bool)])
    meters = ModelMeters(num_classes=2, min_depth=0.1, max_depth=100.0)
    out = SimpleNamespace(residual_flow=torch.zeros(1, 2, 1, 4), ego_warped=None)  # a flow-only step, zero flow
    meters._flow(out, flows, 1, None, torch.eye(3)[None])
    result = meters.flow.compute()
    assert meters.flow_kind == "optical_flow"
    assert result["static_pixels"] == 2  # columns 2 and 3 (column 1's source -1 is half a pixel out)
    assert result["epe_static"] == pytest.approx(2.0)


def test_arguments_that_cannot_evaluate_leave_no_output_folder(evaluated, tmp_path):
    for problem in ({"names": ["a", "b"]}, {"split": "tset"}):
        with pytest.raises(FilterkitError):
            evaluate(evaluated["recipe"], [evaluated["filter"]], out=tmp_path / "e", device="cpu", progress=False,
                     log=lambda _: None, **problem)
        assert not (tmp_path / "e").exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(FilterkitError, match="--out .*file/e: exists and is not a folder"):
        evaluate(evaluated["recipe"], [tmp_path / "missing.pt"], out=tmp_path / "file" / "e", device="cpu")


def test_model_names_from_run_folders(tmp_path):
    paths = [tmp_path / "mcds_vss" / "temporal" / "final.pt", tmp_path / "per_frame" / "geometry" / "final.pt",
             tmp_path / "step_0000100.pt"]
    assert model_names(paths) == ["mcds_vss", "per_frame", "step_0000100"]
    assert model_names([paths[0], paths[0]]) == ["mcds_vss-temporal (1)", "mcds_vss-temporal (2)"]
    stage_1 = tmp_path / "mcds_vss" / "geometry" / "final.pt"  # two stages of one run
    assert model_names([paths[0], stage_1, paths[2]]) == ["mcds_vss-temporal", "mcds_vss-geometry", "step_0000100"]


def test_panel_files_are_named_with_what_a_file_name_holds(tmp_path):
    assert [_file_part(n) for n in ("MCDS-VSS", "mcds_vss-temporal (1)", "run/of 2", "()")] == [
        "MCDS-VSS", "mcds_vss-temporal_1", "run_of_2", "model"]


def test_command_line(evaluated, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_eval_arguments(parser)
    args = parser.parse_args([str(evaluated["recipe"]), "--checkpoint", str(evaluated["filter"]), "--out",
                              str(tmp_path), "--device", "cpu", "--max-sequences", "1", "--names", "ours"])
    assert main(args) == 0
    assert "| ours |" in capsys.readouterr().out
    assert json.loads((tmp_path / "results.json").read_text())["sequences"] == 1


def test_command_line_builds_the_filter_of_another_recipe(evaluated, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_eval_arguments(parser)
    per_frame = write_recipe(tmp_path, "per_frame", model=PER_FRAME)
    common = [str(evaluated["recipe"]), "--checkpoint", str(evaluated["filter"]), "--compare", str(evaluated["filter"]),
              "--out", str(tmp_path / "out"), "--device", "cpu", "--max-sequences", "1", "--names", "own", "other"]
    assert main(parser.parse_args([*common, "--model-recipes", "-", str(per_frame)])) == 0
    models = json.loads((tmp_path / "out" / "results.json").read_text())["models"]
    assert models["own"]["summary"]["residual EPE (moving)"] is not None  # the checkpoint's own filter, object step
    assert models["other"]["summary"]["residual EPE (moving)"] is None  # the per-frame filter: no predict step
    with pytest.raises(FilterkitError, match="expected one per checkpoint \\(2\\), got 1"):
        main(parser.parse_args([*common, "--model-recipes", str(per_frame)]))


def test_labels_beyond_the_models_classes_are_refused(tmp_path):
    recipe = write_recipe(tmp_path, "five", model={"num_classes": 5})  # the scenes hold all 19 train ids
    checkpoint = save_checkpoint(recipe, tmp_path / "five.pt")
    with pytest.raises(DataError, match=r"the labels of .* hold class ids \[5, .*outside the \[0, 5\) of "
                                        r"model.num_classes"):
        evaluate(recipe, [checkpoint], out=tmp_path / "out", device="cpu", progress=False, log=lambda _: None)


def test_frames_the_filter_cannot_run_on_and_clips_longer_than_the_video_name_the_cause(evaluated, tmp_path):
    frames = tmp_path / "video"
    frames.mkdir()
    for i in range(6):
        Image.fromarray(np.full((50, 100, 3), 40 * i, np.uint8)).save(frames / f"frame_{i}.png")
    data = {"dataset": {"name": "frames", "args": {"path": str(frames), "intrinsics": [141.0, 141.0, 49.5, 24.5],
                                                    "size": None}},
            "train_split": "train", "val_split": "train"}
    teacher = {"flow_teacher": {"name": "opencv_dis"}, "split": "train", "panels": 0}
    recipe = write_recipe(tmp_path, "odd", data=data, eval={**teacher, "frames": [0, 1, 2]})
    with pytest.raises(DataError, match=r"frames of 50x100: .*multiples of its stride 8, e.g. 48x96 \(sequence .*\): "
                                        r"resize them"):
        evaluate(recipe, [evaluated["filter"]], out=tmp_path / "out", device="cpu", progress=False, log=lambda _: None)
    recipe = write_recipe(tmp_path, "long", data=data, eval={**teacher, "frames": list(range(8))})
    with pytest.raises(DataError, match=r"the evaluation's sequences \(eval.frames \[0, 1, .*\] on split 'train'\): a "
                                        r"clip with offsets .* spans 8 frames, more than the 6 frames"):
        evaluate(recipe, [evaluated["filter"]], out=tmp_path / "out", device="cpu", progress=False, log=lambda _: None)
