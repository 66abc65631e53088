"""``filterkit infer``: run a trained filter online over a video and write what it sees, frame by frame.

For a video file or a folder of frames, each frame is filtered once, in order (causal, online), and written under
``OUT``::

    seg/<frame>.png          train ids (8-bit, 255 = none)        overlay/<frame>.png   Cityscapes colours on the frame
    depth/<frame>.png        colour-mapped disparity              depth/<frame>.npy     (H, W) float32, model's unit
    residual_flow/<frame>.png  colour wheel (absent on frame 1)   update_gate/<frame>.png  channel mean of u
    stages/<frame>.png       the "effect of each stage" panel: input, ego-compensated, object-compensated, fused, gate
    panels.mp4               the stage panels as a video (mp4v)
    points/<frame>_rgb.ply, points/<frame>_semantic.ply   with --point-cloud

``<frame>`` is the frame file's stem (a folder) or its 6-digit index (a video). Depth, flow and gate are written
at the frame's size; depth is that of the fused state ``s_t`` decoded at full resolution. A picture the model
cannot make (no depth decoder, no predict step, the first frame) is not written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from tqdm import tqdm

from filterkit.api import OnlineFilter, load_model, needs_intrinsics, untrained_modules
from filterkit.data.frames import FramesArgs, FramesDataset, camera_json_places, default_camera_json
from filterkit.data.calibration import check_intrinsics, intrinsics_matrix
from filterkit.data.labels import CLASS_NAMES
from filterkit.errors import CheckpointError, DataError, FilterkitError, VideoEnded
from filterkit.filter.frame_size import frame_size_problem
from filterkit.filter.state import StepOutputs
from filterkit.geometry import resize_flow
from filterkit.outputs import output_folder
from filterkit.recipe import load_recipe
from filterkit.viz import (
    colorize_depth,
    colorize_flow,
    colorize_gate,
    colorize_labels,
    overlay_labels,
    point_cloud,
    stage_panel,
    to_uint8_image,
    write_ply,
)

#: The class whose pixels the point clouds of a model of the Cityscapes classes leave out: the sky has no surface, and
#: a self-supervised depth there is whatever the range's far end is in the model's unit.
SKY = CLASS_NAMES.index("sky")

#: What infer writes under ``OUT`` (module doc): an earlier run's would mix with the next's.
OUTPUTS = ("seg", "overlay", "depth", "residual_flow", "update_gate", "stages", "points", "panels.mp4")


def open_frames(path: Path, intrinsics: tuple[float, float, float, float] | None, size: tuple[int, int] | None,
                stride: int, need_K: bool) -> FramesDataset:
    """The frames of ``path`` one by one, resized to ``size`` (default: the stored size floored to ``stride``).

    Raises:
        DataError: the input cannot be read, or the intrinsics are needed and neither given nor in a camera.json.
    """
    if not path.exists():
        raise DataError(f"missing input: no video file or folder of frames at {path}")
    if intrinsics is not None:
        check_intrinsics(intrinsics_matrix(*intrinsics), "--intrinsics")
    elif not need_K:
        intrinsics = (1.0, 1.0, 0.0, 0.0)  # a placeholder the filter never reads (nor any camera.json there)
    elif default_camera_json(path) is None:
        raise DataError(f"no intrinsics for {path}: the filter warps with depth and ego-motion (or point clouds "
                        f"were asked for); pass --intrinsics fx,fy,cx,cy or put a camera.json at "
                        f"{camera_json_places(path)}")
    frames = FramesDataset(FramesArgs(path=path, intrinsics=intrinsics), split="infer", offsets=(0,),
                           intrinsics_from="--intrinsics")
    if size is None:
        height, width = frames[0].images.shape[-2:]
        if min(height, width) < stride:
            raise DataError(f"{path}: frames of {height}x{width} are smaller than the filter's stride {stride}")
        size = (height // stride * stride, width // stride * stride)
    problem = frame_size_problem(size, stride)
    if problem:
        raise DataError(f"--size {problem}")
    frames.args = frames.args.model_copy(update={"size": size})  # read at each item; the video stays open
    return frames


def _file(out: Path, kind: str, name: str) -> Path:
    (out / kind).mkdir(parents=True, exist_ok=True)
    return out / kind / name


def _save(out: Path, kind: str, name: str, array: np.ndarray) -> None:
    Image.fromarray(array).save(_file(out, kind, name))


def write_frame(out: Path, name: str, image: torch.Tensor, K: torch.Tensor, step: StepOutputs, model: torch.nn.Module,
                *, point_clouds: bool) -> np.ndarray:
    """Writes one frame's files and returns its stage panel.

    Args:
        out: the output folder.
        name: the frame's output name.
        image: ``(3, H, W)`` the frame as filtered.
        K: ``(3, 3)`` its intrinsics.
        step: the filter's outputs for it (batch of 1).
        model: the filter (for the depth of the fused state).
        point_clouds: also write the RGB and semantic PLY files.

    Returns:
        ``(f H + TITLE_HEIGHT, 5 f W, 3)`` uint8 stage panel (``f`` the enlargement of ``tile_images``).
    """
    size = tuple(image.shape[-2:])
    labels = step.logits.argmax(1)[0]
    _save(out, "seg", f"{name}.png", labels.to(torch.uint8).cpu().numpy())
    _save(out, "overlay", f"{name}.png", overlay_labels(image, labels))
    depth = None
    if model.depth_decoder is not None:
        depth = model.estimate_depth(step.state, step.features, strides=(1,)).depth[1][0]  # the frame's size
        np.save(_file(out, "depth", f"{name}.npy"), depth[0].float().cpu().numpy())
        _save(out, "depth", f"{name}.png", colorize_depth(depth))
    if step.residual_flow is not None:
        _save(out, "residual_flow", f"{name}.png", colorize_flow(resize_flow(step.residual_flow, size)[0]))
    gate = None if step.update_gate is None else step.update_gate[0]
    if gate is not None:
        _save(out, "update_gate", f"{name}.png", colorize_gate(F.interpolate(gate[None], size=size)[0]))
    seg_ego = None if step.logits_ego is None else step.logits_ego.argmax(1)[0]
    has_object = step.object_warped is not None and step.logits_propagated is not None
    seg_object = step.logits_propagated.argmax(1)[0] if has_object else None
    panel = stage_panel(image, seg_ego, seg_object, labels, gate)
    _save(out, "stages", f"{name}.png", panel)
    if point_clouds and depth is not None:
        keep = (labels != SKY).cpu().numpy() if model.num_classes == len(CLASS_NAMES) else None
        for kind, colours in (("rgb", to_uint8_image(image)), ("semantic", colorize_labels(labels))):
            write_ply(_file(out, "points", f"{name}_{kind}.ply"), *point_cloud(depth, K, colours, keep=keep))
    return panel


def infer(checkpoint: Path, input: Path, out: Path, *, intrinsics: tuple[float, float, float, float] | None = None,
          point_clouds: bool = False, size: tuple[int, int] | None = None, device: str = "auto", fps: float = 10.0,
          progress: bool = True, recipe: Path | None = None) -> dict[str, object]:
    """Runs a trained filter online over a video file or a folder of frames and writes its outputs (module doc).

    Args:
        checkpoint: a checkpoint written by ``filterkit train``.
        input: a video file or a folder of frames.
        out: the output folder (created).
        intrinsics: ``(fx, fy, cx, cy)`` in pixels of the stored frames; default: ``camera.json`` in the frames
            folder or the folder above it (beside a video file), :func:`~filterkit.data.frames.default_camera_jsons`.
        point_clouds: also write an RGB and a semantic point cloud per frame.
        size: ``(H, W)`` the frames are resized to (intrinsics follow); default: the stored size floored to a
            multiple of the filter's stride.
        device: ``auto`` or a torch device (:func:`filterkit.api.online_device`).
        fps: frame rate of ``panels.mp4``.
        progress: show a progress bar.
        recipe: build this recipe's filter and give it the modules the checkpoint has trained (the per-frame model
            of a stage-1 checkpoint, ``recipes/synthetic/per_frame.yaml``); None: the checkpoint's own recipe, with
            a note naming the modules no stage up to the checkpoint's has trained.

    Returns:
        ``{"frames": n, "size": [H, W], "out": str, "video": str}``.

    Raises:
        DataError: the input cannot be read, or the filter needs intrinsics and none are given; a frame of a folder
            that cannot be read stops the run there, and the error says how many frames were written. A video that
            ends before the frame count its container reports (or breaks off later) is filtered up to its last
            frame that decodes, with a note.
        CheckpointError: the checkpoint cannot be loaded, or point clouds are asked of a filter without a depth
            decoder.
        FilterkitError: ``out`` holds an earlier run's outputs (:data:`OUTPUTS`).
    """
    earlier = [name for name in OUTPUTS if (Path(out) / name).exists()]
    if earlier:
        raise FilterkitError(f"--out {out}: holds the outputs of an earlier infer ({', '.join(earlier)}), which this "
                             "run's would mix with; give another folder or remove them")
    own = recipe is None
    model, recipe, payload = load_model(checkpoint, device, None if own else load_recipe(recipe))
    untrained = untrained_modules(model, payload) if own else []
    if untrained:
        print(f"infer: {checkpoint}: no stage up to {payload['stage']!r} trained the filter's {', '.join(untrained)}, "
              "which run as initialised (--recipe gives the recipe of the model it is, e.g. the per-frame one)")
    if point_clouds and model.depth_decoder is None:
        raise CheckpointError(f"{checkpoint}: its filter has no depth decoder, so there is no depth to lift into the "
                              "point clouds asked for")
    frames = open_frames(Path(input), intrinsics, size, model.stride, needs_intrinsics(model) or point_clouds)
    trained = getattr(recipe.data.dataset.args, "size", None)  # the datasets' frame size, where they resize
    trained = tuple(trained) if isinstance(trained, tuple | list) and len(trained) == 2 else None
    if size is None and trained is not None and trained != tuple(frames.args.size):
        print(f"infer: the frames run at {frames.args.size[0]}x{frames.args.size[1]}, their size as stored (to a "
              f"multiple of the stride); the filter trained at {trained[0]}x{trained[1]} (--size "
              f"{trained[0]}x{trained[1]} runs them at that size)")
    online = OnlineFilter(model, recipe, decode_stages=True)
    out = output_folder(out, "--out")
    video_path = out / "panels.mp4"
    writer, size, done = None, None, 0
    try:
        for index in tqdm(range(len(frames)), desc=f"infer {Path(input).name}", unit="frame", disable=not progress):
            try:
                clip = frames[index]
            except VideoEnded as error:
                if index == 0:
                    raise
                tqdm.write(f"infer: {error}; it ends after {index} frames, all of them filtered")
                break
            except DataError as error:
                if index == 0:
                    raise
                raise DataError(f"{error}\n(the {index} frames before it are filtered and written to {out}, "
                                f"{video_path.name} up to them)") from error
            image, K = clip.images[0], clip.K
            size = [int(n) for n in image.shape[-2:]]
            step = online.step(image, K=K)
            with torch.no_grad():
                panel = write_frame(out, frames.frame_stem(int(clip.frame_ids[0])), image.to(online.device),
                                    K.to(online.device), step, model, point_clouds=point_clouds)
            if writer is None:
                writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (panel.shape[1], panel.shape[0]))
                if not writer.isOpened():
                    raise DataError(f"cannot write video {video_path} (OpenCV has no mp4v encoder here)")
            writer.write(cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
            done += 1
    finally:
        if writer is not None:
            writer.release()
    return {"frames": done, "size": size, "out": str(out), "video": str(video_path)}


def main(args: argparse.Namespace) -> int:
    """``filterkit infer``: prints where the outputs are."""
    summary = infer(args.checkpoint, args.input, args.out, intrinsics=args.intrinsics, point_clouds=args.point_cloud,
                    size=args.size, device=args.device, fps=args.fps, recipe=args.recipe)
    print(f"infer: {summary['frames']} frames of {summary['size'][0]}x{summary['size'][1]} -> {summary['out']} "
          f"(video {summary['video']})")
    return 0
