"""The command line: located recipe errors with exit status 2 and no traceback; the plugin listing."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from PIL import Image

from filterkit.cli import build_parser, main
from filterkit.errors import DataError
from tests.conftest import REPO, TOY_RECIPE


def run_cli(*args: str, pythonpath: str = "") -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (pythonpath, str(REPO)) if p))
    return subprocess.run([sys.executable, "-m", "filterkit", *args], capture_output=True, text=True, env=env,
                          timeout=120)


CASES = {
    "unknown_backbone": (TOY_RECIPE.replace("name: toy_backbone", "name: resnet81"),
                         ":4: model.backbone.name: unknown backbone 'resnet81'; did you mean 'resnet18'"),
    "unknown_top_level_key": (TOY_RECIPE + "evaluation: {}\n", ":28: evaluation: extra inputs are not permitted"),
    "wrong_type": (TOY_RECIPE.replace("batch_size: 4", "batch_size: four"),
                   ":19: stages.0.batch_size: input should be a valid integer"),
    "yaml_syntax": (TOY_RECIPE.replace("frames: [0, 1]", "frames: [0, 1"), ":23: invalid YAML"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_recipe_check_reports_located_errors_without_traceback(case, toy_plugins, tmp_path):
    text, expected = CASES[case]
    path = tmp_path / "recipe.yaml"
    path.write_text(text)
    result = run_cli("recipe", "check", str(path), pythonpath=str(toy_plugins))
    assert result.returncode == 2, result.stderr
    assert f"{path}{expected}" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_recipe_check_and_show_a_valid_recipe(toy_plugins, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("filterkit.registry._default", None)  # discover the toy plugins in this process
    path = tmp_path / "recipe.yaml"
    # the toy filter has no residual flow decoder: its second stage trains the segmentation over pairs instead
    path.write_text(TOY_RECIPE.replace("frames: [0, 1]\n    losses: {residual_flow: 1.0}\n    trainable: "
                                       "[residual_flow_decoder]", "frames: [-1, 0]\n    losses: {segmentation: 1.0}\n"
                                       "    trainable: [segmentation_decoder]"))
    assert main(["recipe", "check", "--no-data", str(path)]) == 0  # the toy dataset is no dataset to read
    out = capsys.readouterr().out
    assert out.strip() == (f"{path}: valid (the data not read: --no-data): backbone toy_backbone, predict [none "
                           "(per-frame)], fusion toy_fusion; dataset toy_dataset; 2 stage(s): first, second")
    assert main(["recipe", "show", str(path)]) == 0
    assert "channels: 64" in capsys.readouterr().out  # defaults are shown


@pytest.mark.parametrize("override, expected", [
    ("stages:\n  - {name: residual_flow, skip: false, trainable: [residual_flow_decoder]}\n",
     ":3: stages.1.trainable: residual_flow_decoder not in this model"),  # at the line of the field
    ("stages:\n  - {name: geometry, batch_size: 1}\n", ":3: stages.0.batch_size: gives 1 clip per process"),
    ("eval:\n  flow_teacher: {name: raft, args: {model: raft_small, weights: no/such.pth}}\n",
     ":2: eval: flow_teacher.args.weights: RAFT weights file 'no/such.pth' does not exist"),  # at its section's line
])
def test_recipe_check_runs_the_checks_training_runs_before_its_first_step(override, expected, tmp_path, capsys):
    """What training would refuse before its first step, without reading data: check says so, exit 2."""
    path = tmp_path / "recipe.yaml"
    path.write_text(f"extends: {REPO / 'recipes/synthetic/per_frame.yaml'}\n{override}")
    assert main(["recipe", "check", str(path)]) == 2
    assert f"{path}{expected}" in capsys.readouterr().err


def test_recipe_check_reads_the_data_as_training_would(tmp_path, capsys):
    frames = tmp_path / "video"
    frames.mkdir()
    for i in range(5):  # too short for the 6-frame clips of stage 3
        Image.fromarray(np.full((64, 128, 3), 20 * i, np.uint8)).save(frames / f"frame_{i}.png")
    path = tmp_path / "recipe.yaml"
    data = f"{{dataset: {{name: frames, args: {{path: {frames}, intrinsics: [141, 141, 63.5, 31.5]}}}}}}"
    path.write_text(f"extends: {REPO / 'recipes/synthetic/tiny.yaml'}\ndata: {data}\n"
                    "stages:\n  - {name: geometry, frames: [-1, 0, 1]}\n"
                    "  - {name: residual_flow, flow_teacher: {name: opencv_dis}}\n")
    assert main(["recipe", "check", str(path)]) == 2
    assert (f"{path}: stage 3 'ego_filter' (stages.2: frames [-5, -4, -3, -2, -1, 0], batch_size 2) on "
            "data.train_split 'train' of data.dataset 'frames': a clip with offsets") in capsys.readouterr().err
    assert main(["recipe", "check", "--no-data", str(path)]) == 0
    assert main(["recipe", "check", str(REPO / "recipes/synthetic/tiny.yaml")]) == 0
    for i in range(5, 7):  # long enough for every stage, not for the tiny recipe's 8 evaluation frames
        Image.fromarray(np.full((64, 128, 3), 20 * i, np.uint8)).save(frames / f"frame_{i}.png")
    capsys.readouterr()
    assert main(["recipe", "check", str(path)]) == 0  # it trains; what its evaluation would say is a note
    assert (f"{path}: note: `filterkit eval` of this recipe would fail: the evaluation's sequences (eval.frames [0, "
            "1, 2, 3, 4, 5, 6, 7] on split 'val'): ") in capsys.readouterr().out


def test_plugins_json_lists_every_group_and_broken_entries(toy_plugins):
    result = run_cli("plugins", "--json", pythonpath=str(toy_plugins))
    table = json.loads(result.stdout)
    assert set(table["groups"]) == {f"filterkit.{g}" for g in (
        "backbones", "seg_heads", "depth_heads", "pose_heads", "flow_heads", "predict_steps", "fusions",
        "flow_teachers", "datasets")}
    rows = {r["name"]: r for r in table["groups"]["filterkit.fusions"]}
    assert rows["toy_fusion"]["status"] == "ok" and rows["toy_fusion"]["distribution"] == "toy-plugins"
    assert rows["broken_fusion"]["status"] == "broken" and "ModuleNotFoundError" in rows["broken_fusion"]["error"]
    assert rows["misfiled_head"]["status"] == "broken" and rows["misfiled_head"]["error"] == (
        "toy_components.Head is not a filterkit.filter.fuse.Fusion, the interface of the group 'filterkit.fusions'")
    assert result.returncode == 1  # a broken plugin is worth a non-zero status, not a crash


def test_every_subcommand_has_help_with_an_example(capsys):
    for command in (["plugins"], ["recipe", "check"], ["recipe", "show"], ["train"], ["synth"], ["summary"],
                    ["eval"], ["infer"], ["bench"]):
        with pytest.raises(SystemExit) as info:
            main([*command, "--help"])
        assert info.value.code == 0
        assert "Example:\n  filterkit " in capsys.readouterr().out


def test_user_errors_exit_2_with_a_message_before_any_work(tmp_path, capsys):
    tiny = str(REPO / "recipes" / "synthetic" / "tiny.yaml")
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    cases = [
        (["train", tiny, "--output", str(a_file)], f"output.dir {a_file}: exists and is not a folder"),
        (["eval", tiny, "--checkpoint", str(tmp_path / "none.pt"), "--names", "a", "b", "--out", str(tmp_path / "e")],
         "--names: expected 1 distinct names, one per checkpoint, that stay distinct in file names (letters, digits, "
         "'.', '-', '_'), got ['a', 'b']"),
        (["eval", tiny, "--checkpoint", "none.pt", "--out", str(a_file / "eval")], "exists and is not a folder"),
        (["synth", "--out", str(tmp_path / "s"), "--frames", "1"], "--frames: expected at least 2 frames"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    for argv, message in ((["bench", tiny, "--repeats", "0"], "argument --repeats: expected a whole number of at "
                                                               "least 1, got '0'"),
                          (["infer", "x", "--checkpoint", "c.pt", "--out", "o", "--fps", "0"],
                           "argument --fps: expected a number above 0, got '0'")):
        with pytest.raises(SystemExit):
            main(argv)
        assert message in capsys.readouterr().err, argv


def test_a_process_of_a_torchrun_job_names_its_rank_and_tells_torchrun(tmp_path, capsys, monkeypatch):
    error_file = tmp_path / "error.json"
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("TORCHELASTIC_ERROR_FILE", str(error_file))
    missing = tmp_path / "no.yaml"
    assert main(["recipe", "check", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("\nerror: rank 1: ") and str(missing) in err
    told = json.loads(error_file.read_text())["message"]
    said = err.removeprefix("\nerror: rank 1: ").rstrip()
    assert told["message"] == f"FilterkitError: {said}"
    assert int(told["extraInfo"]["timestamp"]) > 0
    error_file.unlink()
    monkeypatch.setattr("filterkit.commands.recipe.check", lambda *a, **k: 1 / 0)  # a defect keeps its traceback
    with pytest.raises(ZeroDivisionError):
        main(["recipe", "check", str(missing)])
    assert json.loads(error_file.read_text())["message"]["message"].startswith("ZeroDivisionError")


def test_a_closed_pipe_ends_the_listing_quietly():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    done = subprocess.run(f"{sys.executable} -m filterkit plugins | true", shell=True, capture_output=True,
                          text=True, env=env, timeout=120)  # `true` reads nothing and is gone before the listing
    assert done.stderr == ""


def test_summary_sets_the_counts_beside_the_papers(capsys):
    from filterkit.filter.summary import PAPER_PARAMETERS

    parser = build_parser()
    choices = next(a for a in parser._subparsers._group_actions[0].choices["summary"]._actions if a.dest == "paper")
    assert set(choices.choices) == set(PAPER_PARAMETERS)
    assert main(["summary", str(REPO / "recipes" / "cityscapes" / "mcds_vss_r18.yaml"), "--paper",
                 "deeplabv3plus_r18"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["module", "parameters", "paper", "ours", "/", "paper"]
    assert lines[-1].split()[0] == "total" and 0.95 < float(lines[-1].split()[-1]) < 1.05


def test_an_error_raised_in_a_dataloader_worker_is_reported_without_its_traceback():
    class Broken(torch.utils.data.Dataset):
        def __len__(self):
            return 1

        def __getitem__(self, index):
            raise DataError("label image of size (1024, 2048) for a frame of size (128, 256): y.png")

    with pytest.raises(DataError) as error:
        next(iter(torch.utils.data.DataLoader(Broken(), num_workers=1)))
    assert "Original Traceback" in str(error.value)  # torch's re-raise in the main process
    assert error.value.user_message() == "label image of size (1024, 2048) for a frame of size (128, 256): y.png"
    wrapped = DataError(f"stage 1 'geometry': {error.value}")
    assert wrapped.user_message() == "stage 1 'geometry': label image of size (1024, 2048) for a frame of size " \
                                     "(128, 256): y.png"


def test_recipe_check_with_all_data_lists_every_clip_that_cannot_be_read(tmp_path, capsys):
    frames = tmp_path / "video"
    frames.mkdir()
    for i in range(12):
        Image.fromarray(np.full((64, 128, 3), 20 * i, np.uint8)).save(frames / f"frame_{i}.png")
    (frames / "frame_9.png").write_bytes(b"not a png")  # in the clips of frame 9 only, none of them the first
    path = tmp_path / "recipe.yaml"
    data = f"{{dataset: {{name: frames, args: {{path: {frames}, intrinsics: [141, 141, 63.5, 31.5]}}}}}}"
    path.write_text(f"extends: {REPO / 'recipes/synthetic/tiny.yaml'}\ndata: {data}\n"
                    "stages:\n  - {name: residual_flow, flow_teacher: {name: opencv_dis}}\n")
    assert main(["recipe", "check", str(path)]) == 0  # the first clips read
    capsys.readouterr()
    assert main(["recipe", "check", "--all-data", str(path)]) == 2
    out, err = capsys.readouterr()
    problems = [line for line in err.splitlines() if line.startswith("data.")]
    # frames [-2, 0, 2]: of the anchors 2..9, 7 and 9 read frame 9; [-1, 0]: anchors 9 and 10; [-5, ..., 0]: 9, 10
    # and 11; the frames dataset's validation split is the same folder
    assert f"error: {path}: 14 clip(s) cannot be used:\n" in err and len(problems) == 14
    assert all(p.endswith(f"cannot decode image (corrupt or not an image): {frames / 'frame_9.png'}") for p in problems)
    assert [p.split(": ", 1)[0] for p in problems[:2]] == ["data.train_split 'train', frames [-2, 0, 2], clip 5",
                                                            "data.train_split 'train', frames [-2, 0, 2], clip 7"]
    assert f"{path}: data.train_split 'train', frames [-1, 0]: 11 clips read, 2 with a problem" in out
    (frames / "frame_0.png").write_bytes(b"")  # in the first clips too: the checks before training stop there
    assert main(["recipe", "check", str(path)]) == 2
    assert capsys.readouterr().err.count("cannot decode image") == 1
    assert main(["recipe", "check", "--all-data", str(path)]) == 2
    err = capsys.readouterr().err
    problems = [line for line in err.splitlines() if line.startswith("data.")]
    assert len([p for p in problems if p.endswith("frame_0.png")]) > 0 and len(problems) > 14
    assert f"{path}: and the checks before training stopped at: stage 1 " in err


def test_recipe_check_says_the_mistakes_of_every_stage_at_once(tmp_path, capsys):
    path = tmp_path / "recipe.yaml"
    path.write_text(f"extends: {REPO / 'recipes/synthetic/tiny.yaml'}\n"
                    "stages:\n  - {name: geometry, batch_size: 1}\n"
                    "  - name: residual_flow\n"
                    "    flow_teacher: {name: raft, args: {model: raft_small, weights: no/such.pth}}\n")
    assert main(["recipe", "check", "--no-data", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith(f"error: {path}:3: stages.0.batch_size: gives 1 clip per process")
    assert err[1].startswith(f"{path}:4: stages.1: flow_teacher.args.weights: RAFT weights file 'no/such.pth' does "
                             "not exist")
