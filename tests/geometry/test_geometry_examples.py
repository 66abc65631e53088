"""The examples in the geometry docstrings run and print what they show."""

import doctest

import pytest

from filterkit.geometry import camera, pose, shapes, warp


@pytest.mark.parametrize("module", [camera, pose, shapes, warp], ids=lambda m: m.__name__)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
