"""The frame sizes a filter runs on, said the same way wherever a size is checked."""

import pytest

from filterkit.filter.frame_size import frame_size_problem


@pytest.mark.parametrize(("size", "problem"), [
    ((64, 128), None),
    ((8, 8), None),
    ((50, 100), "50x100: the filter runs on frames whose height and width are positive multiples of its stride 8, "
                "e.g. 48x96"),
    ((64, 130), "64x130: the filter runs on frames whose height and width are positive multiples of its stride 8, "
                "e.g. 64x128"),
    ((4, 64), "4x64: the filter runs on frames whose height and width are positive multiples of its stride 8"),
    ((0, 0), "0x0: the filter runs on frames whose height and width are positive multiples of its stride 8"),
])
def test_a_size_runs_where_height_and_width_are_positive_multiples_of_the_stride(size, problem):
    assert frame_size_problem(size, 8) == problem
