"""filterkit: structured recurrent filters over video, and MCDS-VSS.

``filterkit.load(checkpoint)`` returns a trained filter that runs online, one frame at a time
(:func:`filterkit.api.load`); it is imported on first use so that the command line stays quick.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "load":
        from filterkit.api import load

        return load
    raise AttributeError(f"module 'filterkit' has no attribute {name!r}")
