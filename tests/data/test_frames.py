"""The frames dataset: a folder of frames or a video file, with intrinsics from the recipe, JSON or KITTI."""

from __future__ import annotations

import json
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pydantic
import pytest
import torch

from filterkit.data.frames import FramesArgs, FramesDataset, numbering_gap
from filterkit.data.calibration import intrinsics_matrix, read_camera_json, read_kitti_intrinsics
from filterkit.data.io import read_image
from filterkit.data.video import FFMPEG_LOG_LEVEL, VideoFile
from filterkit.errors import DataError, VideoEnded

H, W = 32, 64
INTRINSICS = (60.0, 62.0, 30.0, 14.0)

# Rectified projections of KITTI raw 2011_09_26 (cameras 02 and 03 share K; the 4th column holds the baseline).
P_RECT_02 = ((721.5377, 0.0, 609.5593, 44.85728), (0.0, 721.5377, 172.854, 0.2163791), (0.0, 0.0, 1.0, 0.002745884))
P_RECT_03 = ((721.5377, 0.0, 609.5593, -339.5242), (0.0, 721.5377, 172.854, 2.199936), (0.0, 0.0, 1.0, 0.002729905))


def write_kitti_calib(path: Path) -> Path:
    """A calib_cam_to_cam.txt in KITTI's format: ``key: values`` lines, numbers in %e."""

    def line(key, values):
        return f"{key}: {' '.join(f'{v:e}' for v in np.ravel(values))}"

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([
        "calib_time: 09-Jan-2012 13:57:47",
        line("corner_dist", [0.0995]),
        line("S_02", [1392, 512]),
        line("K_02", [959.791, 0, 696.0217, 0, 956.9251, 224.1806, 0, 0, 1]),
        line("S_rect_02", [1242, 375]),
        line("P_rect_02", P_RECT_02),
        line("P_rect_03", P_RECT_03),
    ]) + "\n")
    return path


def frame_image(index: int) -> np.ndarray:
    """BGR frame, flat at grey level 10 * index (distinct after video compression)."""
    return np.full((H, W, 3), 10 * index, np.uint8)


def make_folder(root: Path, n: int = 12, name: str = "frame_{}.png") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        assert cv2.imwrite(str(root / name.format(i)), frame_image(i))
    return root


def grey_levels(images: torch.Tensor) -> list[float]:
    return (images.mean(dim=(1, 2, 3)) * 255).tolist()


def frames(path: Path, offsets=(0,), augment: bool = False, **args) -> FramesDataset:
    return FramesDataset(FramesArgs(path=path, **args), split="train", offsets=offsets, augment=augment)


def test_folder_frames_in_natural_order_with_recipe_intrinsics(tmp_path):
    folder = make_folder(tmp_path / "video")
    (folder / "._frame_3.png").write_bytes(b"\0\5\26\7")  # a resource fork a Mac leaves beside a copied file
    data = frames(folder, offsets=(-1, 0, 1), intrinsics=INTRINSICS)
    assert len(data) == 10  # anchors 1..10 of 12 frames
    clip = data[8]  # anchor 9: frame_9.png comes before frame_10.png
    assert clip.frame_ids.tolist() == [8, 9, 10]
    assert grey_levels(clip.images) == pytest.approx([80.0, 90.0, 100.0], abs=1e-3)
    torch.testing.assert_close(clip.K, intrinsics_matrix(*INTRINSICS))
    assert not clip.label_mask.any() and (clip.labels == 255).all()
    assert clip.images.shape == (3, 3, H, W)


def test_a_frame_in_two_files_is_an_error(tmp_path):
    folder = make_folder(tmp_path / "video", n=3)
    assert cv2.imwrite(str(folder / "frame_1.jpg"), frame_image(1))  # the same frame exported twice
    with pytest.raises(DataError, match=rf"the frames folder {folder} holds 1 frame name\(s\) in more than one "
                                        r"file, e.g. frame_1.jpg and frame_1.png: keep one file per frame"):
        frames(folder, intrinsics=INTRINSICS)


def test_anchor_stride_gives_non_overlapping_clips(tmp_path):
    data = frames(make_folder(tmp_path / "video"), offsets=(0, 1, 2), intrinsics=INTRINSICS, anchor_stride=3)
    assert [data[i].frame_ids.tolist() for i in range(len(data))] == [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]]


def test_camera_json_default_and_explicit(tmp_path):
    folder = make_folder(tmp_path / "video", n=3)
    with pytest.raises(DataError, match=f"no intrinsics .*camera.json at {re.escape(str(folder / 'camera.json'))} or "
                                        f"{re.escape(str(tmp_path / 'camera.json'))}"):
        frames(folder)
    K_above = [[9.0, 0.0, 1.0], [0.0, 9.0, 2.0], [0.0, 0.0, 1.0]]  # as filterkit synth's <seq>/camera.json by <seq>/rgb
    (tmp_path / "camera.json").write_text(json.dumps({"K": K_above, "poses": []}))
    torch.testing.assert_close(frames(folder)[0].K, torch.tensor(K_above))
    (folder / "camera.json").write_text(json.dumps({"intrinsic": {"fx": 1.0, "fy": 2.0, "u0": 3.0, "v0": 4.0}}))
    torch.testing.assert_close(frames(folder)[0].K, intrinsics_matrix(1.0, 2.0, 3.0, 4.0))
    K = [[5.0, 0.0, 6.0], [0.0, 7.0, 8.0], [0.0, 0.0, 1.0]]
    (tmp_path / "synth.json").write_text(json.dumps({"K": K, "poses": []}))
    torch.testing.assert_close(frames(folder, camera_json=tmp_path / "synth.json")[0].K, torch.tensor(K))
    with pytest.raises(pydantic.ValidationError, match="intrinsics and camera_json"):
        FramesArgs(path=folder, intrinsics=INTRINSICS, camera_json=tmp_path / "synth.json")


def test_camera_json_errors_name_the_file_and_field(tmp_path):
    bad = tmp_path / "camera.json"
    bad.write_text(json.dumps({"intrinsic": {"fx": 1.0, "fy": 2.0}}))
    with pytest.raises(DataError, match=f"lacks numeric u0, v0: {re.escape(str(bad))}"):
        read_camera_json(bad)
    bad.write_text(json.dumps({"intrinsic": {"fx": True, "fy": 2.0, "u0": 1.0, "v0": 1.0}}))  # a boolean is no number
    with pytest.raises(DataError, match="lacks numeric fx"):
        read_camera_json(bad)
    bad.write_text(json.dumps({"K": [[1, 0, 0], [0, 1, 0], [0, 0, True]]}))
    with pytest.raises(DataError, match="'K' must be a 3x3 matrix of numbers"):
        read_camera_json(bad)
    bad.write_text("{not json")
    with pytest.raises(DataError, match="not valid JSON"):
        read_camera_json(bad)
    with pytest.raises(DataError, match=f"missing camera file: {re.escape(str(tmp_path / 'none.json'))}"):
        read_camera_json(tmp_path / "none.json")


def test_kitti_calibration_gives_the_rectified_intrinsics(tmp_path):
    calib = write_kitti_calib(tmp_path / "2011_09_26" / "calib_cam_to_cam.txt")
    expected = intrinsics_matrix(721.5377, 721.5377, 609.5593, 172.854)
    torch.testing.assert_close(read_kitti_intrinsics(calib), expected)
    torch.testing.assert_close(read_kitti_intrinsics(calib, camera=3), expected)
    folder = tmp_path / "2011_09_26_drive_0001_sync" / "image_02" / "data"
    folder.mkdir(parents=True)
    for i in range(3):  # KITTI's frames, 375x1242
        assert cv2.imwrite(str(folder / f"{i:010d}.png"), np.full((375, 1242, 3), 10 * i, np.uint8))
    torch.testing.assert_close(frames(folder, kitti_calib=calib, size=None)[0].K, expected)
    small = make_folder(tmp_path / "small", n=3)  # frames of another size than the calibration's
    with pytest.raises(DataError, match=rf"the principal point \(609.559, 172.854\) of the intrinsics lies more than "
                                        rf"a frame away from the {H}x{W} frames: they must be in pixels of the frames "
                                        rf"as stored .*: {re.escape(str(calib))}"):
        frames(small, kitti_calib=calib)
    cropped = frames(small, intrinsics=(60.0, 62.0, -20.0, 14.0))  # the left edge cropped past the principal point
    assert cropped.K[0, 2].item() == -20.0
    with pytest.raises(DataError, match=f"no line 'P_rect_01: <12 numbers>': {re.escape(str(calib))}"):
        read_kitti_intrinsics(calib, camera=1)


def make_video(path: Path, n: int) -> Path:
    """A video of ``n`` frames ``frame_image(0 .. n - 1)``: MPEG-4 in an ``.mp4``, MJPG otherwise."""
    codec = "mp4v" if path.suffix == ".mp4" else "MJPG"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 10, (W, H))
    for i in range(n):
        writer.write(frame_image(i))
    writer.release()
    return path


def test_video_file_is_read_with_seeking(tmp_path):
    path = make_video(tmp_path / "drive.avi", 16)
    (tmp_path / "camera.json").write_text(json.dumps({"intrinsic": dict(zip(("fx", "fy", "u0", "v0"), INTRINSICS))}))
    data = frames(path, offsets=(0, 1))
    assert len(data) == 15
    clip = data[9]
    assert clip.frame_ids.tolist() == [9, 10] and clip.sequence == "drive"
    assert grey_levels(clip.images) == pytest.approx([90.0, 100.0], abs=3.0)  # MJPG is lossy
    with pytest.raises(DataError, match=f"spans 17 frames, more than the 16 frames of {re.escape(str(path))}"):
        frames(path, offsets=range(17))


def test_video_file_reads_on_without_reopening_and_pickles_without_its_capture(tmp_path):
    video = VideoFile(make_video(tmp_path / "drive.avi", 8))
    opened = []
    open_capture = video._open
    video._open = lambda: opened.append(1) or open_capture()
    in_order = [grey_levels(video.read([i]))[0] for i in range(8)]  # online inference: one frame at a time
    assert in_order == pytest.approx([10.0 * i for i in range(8)], abs=3.0) and len(opened) == 1
    assert grey_levels(video.read([5, 3])) == pytest.approx([50.0, 30.0], abs=3.0) and len(opened) == 2  # seeks back
    del video._open
    copy = pickle.loads(pickle.dumps(video))  # what a DataLoader worker receives
    assert copy._capture is None and grey_levels(copy.read([6])) == pytest.approx([60.0], abs=3.0)
    video.close()


def test_labels_folder_marks_labelled_frames_and_converts_label_ids(tmp_path):
    folder = make_folder(tmp_path / "video", n=4)
    labels = tmp_path / "labels"
    labels.mkdir()
    cv2.imwrite(str(labels / "frame_2.png"), np.full((H, W), 26, np.uint8))
    clip = frames(folder, offsets=(-1, 0, 1), intrinsics=INTRINSICS, labels=labels, label_format="labelIds")[1]
    assert clip.frame_ids.tolist() == [1, 2, 3]
    assert clip.label_mask.tolist() == [False, True, False]
    assert (clip.labels[1] == 13).all() and (clip.labels[[0, 2]] == 255).all()  # label id 26 is car, train id 13
    cv2.imwrite(str(labels / "frame_1.png"), np.full((H, W), 255, np.uint8))  # train ids: all ignored
    assert (frames(folder, offsets=(0,), intrinsics=INTRINSICS, labels=labels)[1].labels == 255).all()
    with pytest.raises(DataError, match=r"label image holds ids \[26\], which are no train ids \(0-18, 255 ignored\);"
                                        r" if it holds Cityscapes label ids, read it as labelIds: .*frame_2.png"):
        frames(folder, offsets=(0,), intrinsics=INTRINSICS, labels=labels)[2]  # label ids read as train ids
    misnamed = tmp_path / "misnamed"
    misnamed.mkdir()
    cv2.imwrite(str(misnamed / "000002.png"), np.zeros((H, W), np.uint8))  # a video's names for a folder's frames
    with pytest.raises(DataError, match=f"labels folder {re.escape(str(misnamed))} holds no label of any of the 4 "
                                        "frames .*: expected <frame name>.png, e.g. frame_0.png"):
        frames(folder, offsets=(0,), intrinsics=INTRINSICS, labels=misnamed)
    cv2.imwrite(str(labels / "frame_2.png"), np.zeros((H // 2, W), np.uint8))
    with pytest.raises(DataError, match=f"label image of size .*{re.escape(str(labels / 'frame_2.png'))}"):
        frames(folder, offsets=(0,), intrinsics=INTRINSICS, labels=labels)[2]


def test_a_truncated_video_is_as_long_as_the_frames_it_holds(tmp_path):
    """The container of a cut file still reports every frame; the dataset counts the ones that decode."""
    whole = make_video(tmp_path / "whole.avi", 20)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(whole.read_bytes()[: int(0.6 * whole.stat().st_size)])
    assert len(VideoFile(cut)) == 20
    with pytest.warns(UserWarning, match=r"cut.avi holds \d+ frames that decode, its container reports 20 "):
        data = frames(cut, offsets=(0, 1), intrinsics=INTRINSICS)
    assert 1 < data.num_frames < 20 and len(data) == data.num_frames - 1
    assert [data[i].frame_ids.tolist() for i in range(len(data))] == [[i, i + 1] for i in range(len(data))]
    with pytest.raises(VideoEnded):  # where the container's count would have taken a clip
        VideoFile(cut).read([data.num_frames - 1, data.num_frames])
    assert frames(whole, offsets=(0, 1), intrinsics=INTRINSICS).num_frames == 20


def test_ffmpeg_says_nothing_of_a_cut_video_unless_asked(tmp_path):
    """FFmpeg's lines about the damaged stream name no file; VideoFile's errors do."""
    whole = make_video(tmp_path / "whole.avi", 20)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(whole.read_bytes()[: int(0.6 * whole.stat().st_size)])
    count = f"from filterkit.data.video import VideoFile; print(VideoFile({str(cut)!r}).count_decodable())"
    env = {k: v for k, v in os.environ.items() if k != FFMPEG_LOG_LEVEL}
    quiet = subprocess.run([sys.executable, "-c", count], capture_output=True, text=True, env=env, check=True)
    loud = subprocess.run([sys.executable, "-c", count], capture_output=True, text=True, check=True,
                          env={**env, FFMPEG_LOG_LEVEL: "24"})
    assert 1 < int(quiet.stdout) < 20 and quiet.stdout == loud.stdout.splitlines(keepends=True)[-1]
    assert quiet.stderr == "" and "FFMPEG" in loud.stdout + loud.stderr


def test_a_jpeg_frame_is_read_as_stored_whatever_its_exif_orientation(tmp_path):
    from PIL import Image

    path = tmp_path / "rotated.jpg"
    exif = Image.Exif()
    exif[0x0112] = 6  # orientation: rotate 90 degrees to display
    Image.fromarray(frame_image(3)[..., ::-1]).save(path, exif=exif.tobytes())
    assert read_image(path).shape == (3, H, W)


@pytest.mark.parametrize("K", [(0.0, 62.0, 30.0, 14.0), (60.0, float("nan"), 30.0, 14.0)])
def test_intrinsics_that_are_no_camera_name_their_source(tmp_path, K):
    folder = make_folder(tmp_path / "video", n=2)
    with pytest.raises(DataError, match=r"intrinsics must be finite and upper triangular with fx, fy > 0 "
                                        r".*data.dataset.args.intrinsics"):
        frames(folder, intrinsics=K)
    (folder / "camera.json").write_text(json.dumps({"intrinsic": dict(zip(("fx", "fy", "u0", "v0"), K))}))
    with pytest.raises(DataError, match=rf"intrinsics must be finite .*: {re.escape(str(folder / 'camera.json'))}"):
        read_camera_json(folder / "camera.json")


def test_resize_and_augment_keep_K_with_the_frames(tmp_path):
    data = frames(make_folder(tmp_path / "video", n=3), offsets=(0, 1), intrinsics=INTRINSICS, size=(16, 32),
                  hood_crop=0, augment=True)
    clip = data[0]
    assert clip.images.shape == (2, 3, 16, 32)
    assert clip.K[0, 0].item() == pytest.approx(30.0) and clip.K[1, 1].item() == pytest.approx(31.0)
    torch.testing.assert_close(data[0].images, clip.images)


def test_bad_frames_name_the_file(tmp_path):
    folder = make_folder(tmp_path / "video", n=3)
    with pytest.raises(DataError, match=f"data.dataset.args.path: no folder or video file at "
                                        f"{re.escape(str(tmp_path / 'nothing'))}$"):
        frames(tmp_path / "nothing", intrinsics=INTRINSICS)
    with pytest.raises(DataError, match=r"data.dataset.args.path: no folder or video file at \.\./nothing \(relative "
                                        rf"to the working directory {re.escape(str(Path.cwd()))}\)"):
        frames(Path("../nothing"), intrinsics=INTRINSICS)
    (folder / "frame_1.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(DataError, match=f"cannot decode image .*{re.escape(str(folder / 'frame_1.png'))}"):
        frames(folder, intrinsics=INTRINSICS)[1]
    cv2.imwrite(str(folder / "frame_2.png"), np.zeros((H, W + 2, 3), np.uint8))  # no clip holds it with frame 0
    with pytest.raises(DataError, match=f"must share one size .*: {re.escape(str(folder / 'frame_2.png'))} is "
                                        f"{H}x{W + 2}, {re.escape(str(folder / 'frame_0.png'))} is {H}x{W}"):
        frames(folder, offsets=(-1, 0), intrinsics=INTRINSICS)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no image files"):
        frames(empty, intrinsics=INTRINSICS)


def test_the_frame_sizes_are_read_once_while_the_frames_stay_as_they_are(tmp_path, monkeypatch):
    from filterkit.data import frames as frames_module

    folder = make_folder(tmp_path / "video", n=4)
    opened = []
    real_open = frames_module.Image.open
    monkeypatch.setattr(frames_module.Image, "open", lambda path, *a, **k: opened.append(path) or real_open(path))
    frames(folder, intrinsics=INTRINSICS)
    assert len(opened) == 4
    frames(folder, offsets=(-1, 0), intrinsics=INTRINSICS)  # another stage's dataset of the same frames
    assert len(opened) == 4
    cv2.imwrite(str(folder / "frame_3.png"), np.zeros((H, W + 2, 3), np.uint8))  # a frame changed since
    with pytest.raises(DataError, match="must share one size"):
        frames(folder, intrinsics=INTRINSICS)
    assert len(opened) == 8


@pytest.mark.parametrize("suffix", [".avi", ".mp4"])
def test_a_video_dataset_is_read_by_forked_workers(tmp_path, suffix):
    from torch.utils.data import DataLoader

    from filterkit.data.sample import collate_clips

    data = frames(make_video(tmp_path / f"drive{suffix}", 8), offsets=(0, 1), intrinsics=INTRINSICS)
    assert data.video._capture is None  # building the dataset leaves no capture open
    expected = data[3].images  # and now the building process holds one, which a fork copies
    loader = DataLoader(data, batch_size=1, sampler=[3], num_workers=1, multiprocessing_context="fork", timeout=60,
                        collate_fn=collate_clips)
    torch.testing.assert_close(next(iter(loader)).images[0], expected)


def test_intrinsics_of_another_size_than_a_videos_frames_are_refused(tmp_path):
    video = make_video(tmp_path / "drive.mp4", 8)
    (tmp_path / "camera.json").write_text(json.dumps({"K": [[1000, 0, 960], [0, 1000, 540], [0, 0, 1]]}))
    with pytest.raises(DataError, match=rf"the principal point \(960, 540\) of the intrinsics lies more than a frame "
                                        rf"away from the {H}x{W} frames: .*: "
                                        rf"{re.escape(str(tmp_path / 'camera.json'))}"):
        frames(video)
    assert frames(video, intrinsics=INTRINSICS).stored_size == (H, W)


@pytest.mark.parametrize("numbers, gap", [
    ([0, 1, 2, 3], None),
    ([0, 1, 2, 5, 6, 9], "2 gap(s) in the numbers of the frames' names, the first from f_2.png to f_5.png (they step "
                         "by 1 elsewhere)"),
    ([10, 20, 30, 50], "1 gap(s) in the numbers of the frames' names, the first from f_30.png to f_50.png (they step "
                       "by 10 elsewhere)"),
    ([1000, 1033, 1067, 1100, 1133], None),  # time stamps in milliseconds at 30 Hz
    ([0, 1, 3], None),  # no step occurs twice
    ([4], None),
])
def test_a_gap_in_the_frames_numbering_is_found(numbers, gap):
    assert numbering_gap([Path(f"f_{n}.png") for n in numbers]) == gap
    assert numbering_gap([Path("a.png"), Path("b.png"), Path("c_3.png")]) is None


def test_a_frames_folder_with_dropped_frames_warns(tmp_path):
    folder = make_folder(tmp_path / "video", n=6)
    (folder / "frame_3.png").unlink()
    with pytest.warns(UserWarning, match=r"frames folder .*video: 1 gap\(s\) .* from frame_2.png to frame_4.png"):
        assert len(frames(folder, intrinsics=INTRINSICS)) == 5
