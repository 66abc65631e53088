"""Flow teacher ``opencv_dis``: OpenCV's DIS optical flow (Kroeger et al., 2016), a real teacher without weights.

``cv2.DISOpticalFlow.calc(I0, I1)`` returns ``f`` with ``I0(x) ~ I1(x + f(x))``, so ``calc(target, source)`` is
the teacher's flow. Runs on the CPU, on grey values, the pairs of a batch on as many threads as torch's
(``torch.get_num_threads()``): OpenCV releases the GIL, and at 64x128 one pair hardly keeps two cores busy
(``benchmarks/teacher_speed.py``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import Literal

import cv2
import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from filterkit.filter.interfaces import FlowTeacher
from filterkit.registry import PluginArgs

PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
           "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
SETTERS = {"finest_scale": "setFinestScale", "patch_size": "setPatchSize", "patch_stride": "setPatchStride",
           "gradient_descent_iterations": "setGradientDescentIterations",
           "variational_refinement_iterations": "setVariationalRefinementIterations"}  # Args field -> DIS setter


@cache
def _pool(workers: int) -> ThreadPoolExecutor:
    """A thread pool of ``workers`` threads, shared by every DIS teacher of the process."""
    return ThreadPoolExecutor(workers, thread_name_prefix="opencv_dis")


def _grey(image: Tensor) -> np.ndarray:
    rgb = (image.clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


class DISFlow(FlowTeacher):
    """Dense inverse search flow, target -> source."""

    class Args(PluginArgs):
        """Arguments of ``opencv_dis``; each but ``preset`` overrides the preset's setting (None keeps it).

        Attributes:
            preset: OpenCV's speed/quality preset.
            finest_scale: the finest pyramid level the flow is refined on, 0 being the frame itself; None: the
                preset's (1 for ``medium``, half the frame). Small frames need 0: at 64x128 the residual flow of
                moving objects is 0.612 px from the truth with 0, 0.742 with 1 (docs/results.md).
            patch_size: side of the patches matched by inverse search (8 for ``medium``).
            patch_stride: pixels between patches (3 for ``medium``).
            gradient_descent_iterations: per patch and level (25 for ``medium``).
            variational_refinement_iterations: of the smoothing that follows the search at each level (5 for
                ``medium``; 0 turns it off).
        """

        preset: Literal["ultrafast", "fast", "medium"] = "medium"
        finest_scale: int | None = Field(None, ge=0)
        patch_size: int | None = Field(None, ge=2)
        patch_stride: int | None = Field(None, ge=1)
        gradient_descent_iterations: int | None = Field(None, ge=1)
        variational_refinement_iterations: int | None = Field(None, ge=0)

    def __init__(self, args: Args):
        super().__init__()
        self.preset = PRESETS[args.preset]
        self.settings = {setter: getattr(args, name) for name, setter in SETTERS.items()
                         if getattr(args, name) is not None}

    def _flow(self, source: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``(H, W, 2)`` flow of one grey pair; a DIS object of its own, as the pairs run on several threads."""
        dis = cv2.DISOpticalFlow_create(self.preset)
        for setter, value in self.settings.items():
            getattr(dis, setter)(value)
        return dis.calc(target, source, None)

    @torch.no_grad()
    def forward(self, source: Tensor, target: Tensor) -> Tensor:
        pairs = [(_grey(s), _grey(t)) for s, t in zip(source, target)]
        workers = min(len(pairs), torch.get_num_threads())
        run = map if workers < 2 else _pool(workers).map
        flows = torch.stack([torch.from_numpy(f) for f in run(lambda p: self._flow(*p), pairs)])
        return flows.permute(0, 3, 1, 2).to(device=target.device, dtype=target.dtype)
