"""``filterkit infer`` and ``filterkit.load`` on a few synthetic frames with a randomly initialised tiny filter."""

from __future__ import annotations

import argparse
import json
import re
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
import torch
from PIL import Image
from tiny_checkpoints import PER_FRAME, one_thread, save_checkpoint, write_recipe

from filterkit.api import OnlineFilter, OnlineInputError, load
from filterkit.arguments import add_infer_arguments, parse_intrinsics, parse_size
from filterkit.data.synthetic.dataset import SyntheticArgs, SyntheticDataset
from filterkit.data.video import VideoFile
from filterkit.errors import DataError, FilterkitError, VideoEnded
from filterkit.infer import SKY, infer, main
from filterkit.viz.panels import MIN_TILE_WIDTH, TITLE_HEIGHT

H, W, FRAMES = 64, 128, 3
F = -(-MIN_TILE_WIDTH // W)  # the panels' enlargement

@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    with one_thread():
        yield


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A folder of three rendered frames with a camera.json, and checkpoints of the tiny filter and per-frame model."""
    root = tmp_path_factory.mktemp("infer")
    clip = SyntheticDataset(SyntheticArgs(size=(H, W), frames_per_sequence=FRAMES,
                                          sequences={"train": 0, "val": 1, "test": 0}),
                            split="val", offsets=list(range(FRAMES)))[0]
    frames = root / "frames"
    frames.mkdir()
    for t, image in enumerate(clip.images):
        Image.fromarray((image.permute(1, 2, 0) * 255).round().byte().numpy()).save(frames / f"f_{t + 8}.png")
    (frames / "camera.json").write_text(json.dumps({"K": clip.K.tolist()}))
    filter_ckpt = save_checkpoint(write_recipe(root), root / "filter.pt")
    per_frame_ckpt = save_checkpoint(write_recipe(root, "per_frame", model=PER_FRAME), root / "per_frame.pt")
    return {"root": root, "frames": frames, "K": clip.K, "images": clip.images, "filter": filter_ckpt,
            "per_frame": per_frame_ckpt}


def test_infer_writes_every_output_with_the_frame_size(workspace, tmp_path):
    out = tmp_path / "out"
    summary = infer(workspace["filter"], workspace["frames"], out, point_clouds=True, progress=False)
    assert summary["frames"] == FRAMES and summary["size"] == [H, W]
    names = ["f_8", "f_9", "f_10"]  # natural order of the frame files
    for name in names:
        seg = np.array(Image.open(out / "seg" / f"{name}.png"))
        assert seg.shape == (H, W) and seg.dtype == np.uint8 and seg.max() < 19
        assert np.array(Image.open(out / "overlay" / f"{name}.png")).shape == (H, W, 3)
        depth = np.load(out / "depth" / f"{name}.npy")
        assert depth.shape == (H, W) and depth.dtype == np.float32 and 0.1 <= depth.min() <= depth.max() <= 100.0
        assert np.array(Image.open(out / "depth" / f"{name}.png")).shape == (H, W, 3)
        assert np.array(Image.open(out / "stages" / f"{name}.png")).shape == (F * H + TITLE_HEIGHT, 5 * F * W, 3)
        for kind in ("rgb", "semantic"):
            header = (out / "points" / f"{name}_{kind}.ply").read_bytes().split(b"end_header\n")[0].decode()
            vertices = int(header.split("element vertex ")[1].split()[0])
            assert vertices == (seg != SKY).sum() > 0  # every pixel but those segmented as sky
    # the first frame is segmented directly: it has no residual flow and no update gate
    for kind in ("residual_flow", "update_gate"):
        assert sorted(p.stem for p in (out / kind).iterdir()) == sorted(names[1:])
        assert np.array(Image.open(out / kind / "f_9.png")).shape == (H, W, 3)
    video = cv2.VideoCapture(str(out / "panels.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    assert (int(video.get(cv2.CAP_PROP_FRAME_WIDTH)), int(video.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (
        5 * F * W, F * H + TITLE_HEIGHT)


def test_infer_reads_a_video_file_and_resizes(workspace, tmp_path):
    video_path = tmp_path / "drive.mp4"
    writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (W + 6, H + 4))
    for image in workspace["images"]:
        rgb = (image.permute(1, 2, 0) * 255).round().byte().numpy()
        writer.write(cv2.cvtColor(cv2.resize(rgb, (W + 6, H + 4)), cv2.COLOR_RGB2BGR))
    writer.release()
    out = tmp_path / "out"
    K = workspace["K"]
    summary = infer(workspace["filter"], video_path, out, progress=False,
                    intrinsics=(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])))
    assert summary["size"] == [H, W]  # 68 x 134 floored to the stride 8
    assert sorted(p.name for p in (out / "seg").iterdir()) == ["000000.png", "000001.png", "000002.png"]


def test_frames_of_another_size_than_the_filter_trained_at_are_run_as_stored_with_a_note(workspace, tmp_path,
                                                                                          capsys):
    large = tmp_path / "large"
    large.mkdir()
    for i, image in enumerate(workspace["images"]):
        rgb = (image.permute(1, 2, 0) * 255).round().byte().numpy()
        Image.fromarray(cv2.resize(rgb, (2 * W, 2 * H))).save(large / f"f_{i}.png")
    assert infer(workspace["per_frame"], large, tmp_path / "a", progress=False)["size"] == [2 * H, 2 * W]
    assert (f"infer: the frames run at {2 * H}x{2 * W}, their size as stored (to a multiple of the stride); the filter "
            f"trained at {H}x{W} (--size {H}x{W} runs them at that size)") in capsys.readouterr().out
    assert infer(workspace["per_frame"], large, tmp_path / "b", size=(H, W), progress=False)["size"] == [H, W]
    assert "infer: the frames run" not in capsys.readouterr().out


def test_a_video_shorter_than_its_container_reports_is_filtered_to_its_end(workspace, tmp_path, monkeypatch):
    video_path = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    for image in workspace["images"]:
        writer.write(cv2.cvtColor((image.permute(1, 2, 0) * 255).round().byte().numpy(), cv2.COLOR_RGB2BGR))
    writer.release()
    reported = VideoFile.__init__

    def overestimated(self, path):  # as variable-frame-rate containers do
        reported(self, path)
        self.num_frames = self.reported_frames = self.num_frames + 2

    monkeypatch.setattr(VideoFile, "__init__", overestimated)
    K = workspace["K"]
    with pytest.warns(UserWarning, match=f"{re.escape(str(video_path))} holds {FRAMES} frames that decode, its "
                                         f"container reports {FRAMES + 2} .*: the dataset reads the {FRAMES}"):
        summary = infer(workspace["filter"], video_path, tmp_path / "out", progress=False,
                        intrinsics=(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])))
    assert summary["frames"] == FRAMES
    assert len(list((tmp_path / "out" / "seg").iterdir())) == FRAMES
    with pytest.raises(VideoEnded, match=f"frame {FRAMES + 1} of video file"):  # training still refuses it
        VideoFile(video_path).read([FRAMES + 1])


def test_a_broken_frame_stops_infer_there_and_an_earlier_runs_outputs_are_not_mixed_in(workspace, tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, image in enumerate(workspace["images"]):
        Image.fromarray((image.permute(1, 2, 0) * 255).round().byte().numpy()).save(frames / f"f_{i}.png")
    (frames / "f_1.png").write_bytes((frames / "f_1.png").read_bytes()[:40])  # truncated
    out = tmp_path / "out"
    with pytest.raises(DataError, match=rf"f_1.png.*\n\(the 1 frames before it are filtered and written to {out}, "
                                        r"panels.mp4 up to them\)") as error:
        infer(workspace["per_frame"], frames, out, progress=False)
    assert [p.name for p in (out / "seg").iterdir()] == ["f_0.png"]
    assert "frames before it" not in str(error.value.__cause__)
    with pytest.raises(FilterkitError, match=rf"--out {out}: holds the outputs of an earlier infer \(seg, overlay, "
                                             r"depth, stages, panels.mp4\), which this run's would mix with"):
        infer(workspace["per_frame"], workspace["frames"], out, progress=False)
    assert [p.name for p in (out / "seg").iterdir()] == ["f_0.png"]


def test_missing_intrinsics_is_a_clear_error_only_when_needed(workspace, tmp_path):
    bare = tmp_path / "bare"
    bare.mkdir()
    for p in workspace["frames"].glob("*.png"):
        (bare / p.name).write_bytes(p.read_bytes())
    with pytest.raises(DataError, match="--intrinsics fx,fy,cx,cy"):
        infer(workspace["filter"], bare, tmp_path / "a", progress=False)
    with pytest.raises(DataError, match="no video file or folder of frames at"):
        infer(workspace["filter"], tmp_path / "nowhere", tmp_path / "a", progress=False)
    summary = infer(workspace["per_frame"], bare, str(tmp_path / "b"), progress=False)  # no ego step: no K needed
    assert summary["frames"] == FRAMES and not (tmp_path / "b" / "residual_flow").exists()
    (bare / "camera.json").write_text(json.dumps({"K": [[2262.5, 0, 1096.9], [0, 2265.3, 513.1], [0, 0, 1]]}))
    with pytest.raises(DataError, match=r"the principal point \(1096.9, 513.1\) .* more than a frame away"):
        infer(workspace["filter"], bare, tmp_path / "e", progress=False)  # the full-size camera's, used
    assert infer(workspace["per_frame"], bare, tmp_path / "f", progress=False)["frames"] == FRAMES  # never read
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    Image.fromarray(np.zeros((4, 6, 3), np.uint8)).save(tiny / "f_0.png")
    with pytest.raises(DataError, match=r"tiny: frames of 4x6 are smaller than the filter's stride 8"):
        infer(workspace["per_frame"], tiny, tmp_path / "c", progress=False)
    with pytest.raises(DataError, match=r"fx, fy > 0 .*: --intrinsics"):
        infer(workspace["filter"], workspace["frames"], tmp_path / "d", progress=False,
              intrinsics=(-60.0, 60.0, 31.5, 15.5))
    with pytest.raises(DataError, match=r"the principal point \(1096.9, 513.1\) .* more than a frame away .*: "
                                        r"--intrinsics$"):  # the flag given, not a recipe field
        infer(workspace["filter"], workspace["frames"], tmp_path / "d", progress=False,
              intrinsics=(2262.5, 2265.3, 1096.9, 513.1))


@pytest.mark.filterwarnings("ignore:.*no stage up to:UserWarning")  # the tiny checkpoints are of stage 1
@pytest.mark.filterwarnings("ignore:intrinsics. the principal point:UserWarning")  # half frames, the whole's camera
def test_load_api_steps_frame_by_frame(workspace):
    online = load(workspace["filter"], intrinsics=workspace["K"], device="cpu")
    first = online.step(workspace["images"][0])
    second = online.step((workspace["images"][1].permute(1, 2, 0) * 255).round().byte().numpy())
    assert first.logits.shape == (1, 19, H, W) and first.pose is None
    # the residual flow on the grid of the recipe's flow head, which reads pixels at stride 4
    assert second.pose.shape == (1, 4, 4) and second.residual_flow.shape == (1, 2, H // 4, W // 4)
    online.reset()
    assert online.step(workspace["images"][2]).pose is None  # a new video starts
    with pytest.raises(FilterkitError, match="needs the camera intrinsics"):
        load(workspace["filter"], device="cpu").step(workspace["images"][0])
    with pytest.raises(FilterkitError, match="frame: expected"):
        online.step(torch.zeros(2, 3, H, W))
    with pytest.raises(FilterkitError, match=rf"frame: {H // 2}x{W}, but this video's frames are {H}x{W}; call reset"):
        online.step(workspace["images"][0][:, : H // 2])  # another video's frames, without reset()
    online.reset()
    assert online.step(workspace["images"][0][:, : H // 2]).pose is None
    with pytest.raises(FilterkitError, match=r"intrinsics: expected \(fx, fy, cx, cy\) or a \(3, 3\) matrix in "
                                             r"pixels, got shape \(2, 3\)"):
        load(workspace["filter"], intrinsics=torch.ones(2, 3), device="cpu")
    with pytest.raises(FilterkitError, match=r"intrinsics: expected \(fx, fy, cx, cy\) or a \(3, 3\) matrix .*\(1, 2"):
        load(workspace["filter"], intrinsics=(1, 2, 3), device="cpu")


@pytest.mark.filterwarnings("ignore:.*no stage up to:UserWarning")  # the tiny checkpoints are of stage 1
@pytest.mark.filterwarnings("ignore:intrinsics. the principal point:UserWarning")  # half frames, the whole's camera
def test_a_state_set_from_another_online_filter_continues_its_video(workspace):
    """Everything the filter remembers is ``online.state``: another filter given it goes on as the first would."""
    images = workspace["images"]
    first, second = (load(workspace["filter"], intrinsics=workspace["K"], device="cpu") for _ in range(2))
    first.step(images[0])
    second.state = first.state
    torch.testing.assert_close(second.step(images[1]).logits, first.step(images[1]).logits, rtol=0, atol=0)
    second.reset()
    second.step(images[0][:, : H // 2])
    first.state = second.state  # a state of another video's size
    with pytest.raises(OnlineInputError, match=rf"frame: {H}x{W}, but this video's frames are {H // 2}x{W}; call "
                                               r"reset\(\)"):
        first.step(images[2])
    first.state = {"scene": torch.zeros(1)}
    with pytest.raises(OnlineInputError, match=r"state: expected a filterkit.filter.FilterState or None, got dict"):
        first.step(images[2])


@pytest.mark.filterwarnings("ignore:.*no stage up to:UserWarning")  # the tiny checkpoints are of stage 1
def test_the_online_filter_refuses_what_it_cannot_filter(workspace):
    """Frames, intrinsics and devices of another form are errors naming them, before they reach the state."""
    online = load(workspace["filter"], intrinsics=workspace["K"], device="cpu")
    frame = workspace["images"][0]
    for bad, match in [(frame * 255, r"values in \[0, 1\], got \[\d+, 2\d\d\]"),  # a frame in [0, 255]
                       (frame.clone().index_fill_(1, torch.tensor([3]), float("nan")), "not finite"),
                       (Image.fromarray(np.zeros((H, W, 3), np.uint8)), "torch tensor or a numpy array, got Image"),
                       (frame.numpy(), r"\(H, W, 3\) uint8 RGB array, got \(3, "),
                       (frame[:1], rf"float \(3, H, W\) or \(1, 3, H, W\) tensor, got \(1, {H}, {W}\) "),
                       (frame.permute(1, 2, 0), rf"tensor, got \({H}, {W}, 3\) torch.float32")]:  # as given
        with pytest.raises(FilterkitError, match=match):
            online.step(bad)
    assert online.state is None  # nothing was filtered
    fx, fy, cx, cy = (workspace["K"][i, j].item() for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
    for bad, match in [((0.0, fy, cx, cy), "fx, fy > 0"), ((fx, float("nan"), cx, cy), "finite"),
                       ("100,100,63,31", "expected \\(fx, fy, cx, cy\\)")]:
        with pytest.raises(OnlineInputError, match=match):  # a ValueError too, as the docs promise
            load(workspace["filter"], intrinsics=bad, device="cpu")
        with pytest.raises(ValueError, match=match):
            online.step(frame, K=bad)
    with pytest.raises(OnlineInputError, match=rf"the principal point \(960, 540\) of the intrinsics lies more than a "
                                               rf"frame away from the {H}x{W} frames"):  # the full-size camera's
        online.step(frame, K=(1000.0, 1000.0, 960.0, 540.0))
    assert online.state is None
    for bad, match in [((True, True, True, True), "expected \\(fx, fy, cx, cy\\)"),
                       ([[fx, 0, cx], [3.0, fy, cy], [0, 0, 1]], "upper triangular")]:
        with pytest.raises(OnlineInputError, match=match):
            online.step(frame, K=np.array(bad) if isinstance(bad[0], list) else bad)
    with pytest.raises(OnlineInputError, match=r"frame: expected an \(H, W, 3\) uint8 RGB array, got \(0, 0, 3\)"):
        online.step(np.zeros((0, 0, 3), np.uint8))
    with pytest.raises(OnlineInputError, match=r"frame: expected a float \(3, H, W\) .* got \(3, 0, 0\)"):
        online.step(torch.zeros(3, 0, 0))
    assert online.state is None
    for device in ("gpu", "mps", "meta"):
        with pytest.raises(FilterkitError, match=f"device: expected auto, cpu, cuda or a CUDA device such as "
                                                 f"'cuda:1', got '{device}'"):
            load(workspace["filter"], intrinsics=(fx, fy, cx, cy), device=device)
    with pytest.raises(FilterkitError, match=rf"device: 'cuda:{torch.cuda.device_count()}', but this machine shows "
                                             rf"{torch.cuda.device_count()} CUDA device\(s\)"):
        load(workspace["filter"], intrinsics=(fx, fy, cx, cy), device=f"cuda:{torch.cuda.device_count()}")
    # the same frame as float64 or overshooting [0, 1] by an antialiased resize's rounding, the camera as a (3, 3)
    # matrix or as four numpy numbers: the same outputs
    matrix = workspace["K"].double().numpy()
    white = frame.clone()
    white[:, 0, 0] = 1.0
    overshoot = white.clone()
    overshoot[:, 0, 0] = 1 + 2.4e-7
    four = np.array([fx, fy, cx, cy], np.float32)
    reference = load(workspace["filter"], intrinsics=(fx, fy, cx, cy), device="cpu")
    for given, first, camera in [(frame.double(), frame, None), (overshoot, white, None), (frame, frame, matrix),
                                 (frame, frame, torch.from_numpy(matrix)), (frame, frame, four),
                                 (frame, frame, tuple(four))]:
        online.reset(), reference.reset()
        expected, out = reference.step(first), online.step(given, K=camera)
        expected, out = reference.step(workspace["images"][1]), online.step(workspace["images"][1], K=camera)
        torch.testing.assert_close(out.logits, expected.logits)
    # an (H, W, 3) uint8 view with negative strides, as frame[..., ::-1] turns OpenCV's BGR into RGB
    bgr = np.ascontiguousarray((frame.permute(1, 2, 0) * 255).round().byte().numpy()[..., ::-1])
    online.reset(), reference.reset()
    torch.testing.assert_close(online.step(bgr[..., ::-1]).logits, reference.step(bgr[..., ::-1].copy()).logits,
                               rtol=0, atol=0)
    rgb = bgr[..., ::-1].copy()
    rgb.flags.writeable = False  # as np.asarray of a PIL image gives it
    online.reset(), reference.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch warns of a read-only array it is given
        torch.testing.assert_close(online.step(rgb).logits, reference.step(bgr[..., ::-1].copy()).logits,
                                   rtol=0, atol=0)
    online.reset()
    # the cameras of frames twice and half the size, off the centre or centred
    for other in ((2 * fx, 2 * fy, 2 * cx, 2 * cy), (2 * fx, 2 * fy, W - 0.5, H - 0.5), (fx / 2, fy / 2, W / 4, H / 4)):
        online.reset()
        with pytest.warns(UserWarning, match=rf"the principal point \({other[2]:g}, {other[3]:g}\) lies more than a "
                                             rf"fifth of the {H}x{W} frame from its centre: are they those of "
                                             r"another frame size\?") as warned:
            online.step(frame, K=other)
        assert warned[0].filename == __file__  # said at the caller's line
    assert not any(p.requires_grad for p in online.model.parameters())  # a step outside no_grad builds no graph
    small = load(workspace["filter"], intrinsics=(fx, fy, cx, cy), device="cpu")
    with pytest.raises(ValueError, match=r"the filter does not run on frames of 8x8 \(a state grid of 1x1\)"):
        small.step(frame[:, :8, :8], K=(fx, fy, 3.5, 3.5))  # found at the first frame, not the second
    with pytest.raises(FilterkitError, match=r"^frame of 60x124: the filter runs on frames whose height and width are "
                                             r"positive multiples of its stride 8, e.g. 56x120$"):
        small.step(frame[:, :60, :124])
    assert small.state is None


@pytest.mark.filterwarnings("ignore:.*no stage up to:UserWarning")  # the tiny checkpoints are of stage 1
def test_online_filters_of_one_model_run_in_threads(workspace):
    """Everything a video's filtering keeps is its ``OnlineFilter``'s state, not the model's modules: two threads
    filtering with one loaded model give what one filter gives alone, to the bit."""
    loaded = load(workspace["filter"], intrinsics=workspace["K"], device="cpu")
    images, steps, start = workspace["images"], 12, threading.Barrier(2)

    def filtered(wait: bool) -> list[torch.Tensor]:
        online = OnlineFilter(loaded.model, loaded.recipe, workspace["K"])
        if wait:
            start.wait()
        return [online.step(images[t % FRAMES]).logits for t in range(steps)]

    alone = filtered(False)
    with ThreadPoolExecutor(2) as pool:
        runs = [run.result() for run in [pool.submit(filtered, True) for _ in range(2)]]
    for logits in runs:
        for t in range(steps):
            torch.testing.assert_close(logits[t], alone[t], rtol=0, atol=0)


def test_an_earlier_stages_checkpoint_warns_of_the_modules_it_did_not_train(workspace):
    """The tiny checkpoints are of stage 1: the full filter's update gate and flow decoder are as initialised."""
    with pytest.warns(UserWarning, match=r"filter.pt: no stage up to 'random' trained the filter's feature_fusion, "
                                         r"residual_flow_decoder; give load\(..., recipe=\)"):
        load(workspace["filter"], intrinsics=workspace["K"], device="cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        per_frame = load(workspace["filter"], intrinsics=workspace["K"], device="cpu",
                         recipe=workspace["root"] / "per_frame.yaml")
    assert not per_frame.model.predict_steps and per_frame.step(workspace["images"][0]).logits.shape == (1, 19, H, W)


def test_argument_parsers(capsys):
    assert parse_intrinsics("100,101.5,63.5,31.5") == (100.0, 101.5, 63.5, 31.5)
    assert parse_size("256x512") == (256, 512)
    for bad in ("1,2,3", "100,100,nan,31.5", "inf,100,63.5,31.5"):
        with pytest.raises(ValueError, match="fx,fy,cx,cy"):
            parse_intrinsics(bad)
    with pytest.raises(ValueError, match="HxW"):
        parse_size("256*512")
    parser = argparse.ArgumentParser()
    add_infer_arguments(parser)
    with pytest.raises(SystemExit):  # argparse prints the parser's message, not "invalid parse_size value"
        parser.parse_args(["frames", "--checkpoint", "c.pt", "--out", "o", "--size", "12"])
    assert "argument --size: expected HxW (e.g. 256x512), got '12'" in capsys.readouterr().err


def test_modules_no_stage_trained_are_noted_unless_the_recipe_of_the_model_is_given(workspace, tmp_path, capsys):
    K = workspace["K"]
    intrinsics = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    infer(workspace["filter"], workspace["frames"], tmp_path / "own", intrinsics=intrinsics, progress=False)
    assert (f"infer: {workspace['filter']}: no stage up to 'random' trained the filter's feature_fusion, "
            "residual_flow_decoder, which run as initialised (--recipe gives") in capsys.readouterr().out
    per_frame = write_recipe(tmp_path, "per_frame", model=PER_FRAME)
    summary = infer(workspace["filter"], workspace["frames"], tmp_path / "pf", intrinsics=intrinsics, progress=False,
                    recipe=per_frame)
    assert summary["frames"] == FRAMES and "no stage up to" not in capsys.readouterr().out
    assert not (tmp_path / "pf" / "update_gate").exists() and (tmp_path / "own" / "update_gate").exists()


def test_command_line(workspace, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_infer_arguments(parser)
    K = workspace["K"]
    args = parser.parse_args([str(workspace["frames"]), "--checkpoint", str(workspace["per_frame"]), "--out",
                              str(tmp_path / "cli"), "--size", "32x64", "--device", "cpu", "--intrinsics",
                              f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"])
    assert main(args) == 0
    assert "3 frames of 32x64" in capsys.readouterr().out
    assert np.array(Image.open(tmp_path / "cli" / "seg" / "f_8.png")).shape == (32, 64)
