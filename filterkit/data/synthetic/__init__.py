"""Synthetic moving-camera driving scenes with full ground truth: the embedded default dataset.

``make_scene(seed, frames)`` draws a street grid, its city, road users and the camera's drive; ``Renderer`` ray
casts it with every ground-truth map; ``SyntheticDataset`` serves clips of it (dataset ``synthetic``);
``write_dataset`` writes it to disk (``filterkit synth``). See ``docs/data.md``, section "Synthetic scenes".
"""

from filterkit.data.synthetic.dataset import SPLIT_SEEDS, SplitSizes, SyntheticArgs, SyntheticDataset
from filterkit.data.synthetic.nuisance import Nuisance
from filterkit.data.synthetic.render import Frame, Renderer
from filterkit.data.synthetic.scene import Scene, make_scene
from filterkit.data.synthetic.sequence import Frames, RenderedSequence, cityscapes_intrinsics
from filterkit.data.synthetic.writer import write_dataset

__all__ = [
    "SPLIT_SEEDS", "Frame", "Frames", "Nuisance", "RenderedSequence", "Renderer", "Scene", "SplitSizes",
    "SyntheticArgs", "SyntheticDataset", "cityscapes_intrinsics", "make_scene", "write_dataset",
]
