"""Parameter count per paper module (``filterkit summary RECIPE``), beside the paper's appendix tables."""

from __future__ import annotations

from torch import nn

from filterkit.filter.paper_modules import PAPER_MODULES
from filterkit.filter.structured import StructuredFilter

#: Learnable parameters per module in the paper's appendix tables ("Throughput, inference speed and number of
#: learnable parameters"), for the DeepLabV3+ (ResNet18) and the HRNetV2 (W18) variants.
PAPER_PARAMETERS = {
    "deeplabv3plus_r18": dict(zip((*PAPER_MODULES, "total"), (
        15.3e6, 4.8e6, 2.8e6, 1.6e6, 1.9e6, 2.7e6, 2.6e6, 1.3e6, 32.9e6))),
    "hrnetv2_w18": dict(zip((*PAPER_MODULES, "total"), (
        9.5e6, 5.0e6, 2.8e6, 1.6e6, 1.9e6, 2.9e6, 2.6e6, 78.8e3, 26.2e6))),
}


def count_parameters(module: nn.Module) -> int:
    """The number of parameters of ``module`` (learnable or not)."""
    return sum(p.numel() for p in module.parameters())


def module_parameters(model: StructuredFilter) -> dict[str, int]:
    """Learnable parameters of each paper module (0 for a module the filter lacks) and of the whole filter.

    Returns:
        ``{name: count}`` for every name of ``PAPER_MODULES``, in that order, then ``"total"``.
    """
    present = model.paper_modules()
    counts = {name: count_parameters(present[name]) if name in present else 0 for name in PAPER_MODULES}
    counts["total"] = count_parameters(model)
    return counts


def parameters_text(n: float) -> str:
    """A parameter count as the tables print it: ``2.36M``, ``120.0K``, ``0``."""
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.1f}K" if n else "0"


def format_parameters(counts: dict[str, int], reference: dict[str, float] | None = None) -> str:
    """A text table of :func:`module_parameters`, with a reference column (e.g. ``PAPER_PARAMETERS[...]``)."""
    rows = [("module", "parameters") + (("paper", "ours / paper") if reference else ())]
    for name, n in counts.items():
        row = (name, parameters_text(n))
        if reference:
            ref = reference.get(name, 0)
            row += (parameters_text(ref), f"{n / ref:.2f}" if ref else "-")
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)
