from __future__ import annotations

import numpy as np
from PIL import Image

from filterkit.outputs import LOCK_NAME, hold_folder, write_png_atomic


def test_png_written_atomically_reads_back_as_written(tmp_path):
    image = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    labels = np.arange(35, dtype=np.uint8).reshape(5, 7)
    write_png_atomic(tmp_path / "a" / "rgb.png", image)
    write_png_atomic(tmp_path / "a" / "labels.png", labels)
    assert np.array_equal(np.asarray(Image.open(tmp_path / "a" / "rgb.png")), image)
    assert np.array_equal(np.asarray(Image.open(tmp_path / "a" / "labels.png")), labels)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["labels.png", "rgb.png"]  # no temporary file left


def test_the_lock_names_every_process_of_a_torchrun_job(tmp_path):
    with hold_folder(tmp_path, [(101, "node-a"), (202, "node-b")]):
        assert (tmp_path / LOCK_NAME).read_text() == ("the 2 processes of a torchrun job: 101 on node-a (rank 0), 202 "
                                                      "on node-b (rank 1)\n")

