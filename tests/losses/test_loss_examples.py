"""The examples in the loss docstrings run and print what they show."""

import doctest

import pytest

from filterkit.losses import flow, masked, photometric, segmentation, smoothness, temporal


@pytest.mark.parametrize(
    "module", [flow, masked, photometric, segmentation, smoothness, temporal], ids=lambda m: m.__name__
)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
