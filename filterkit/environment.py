"""What a run's numbers depend on besides its recipe and seed: the CPU, the kernels PyTorch picks for it, the thread
count and the library versions. The same recipe gives the same table only where all of these agree
(docs/results-history.md, "The same command on another machine")."""

from __future__ import annotations

import platform
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import torch

# the libraries scripts/constraints.txt fixes
PACKAGES = ("torch", "torchvision", "timm", "kornia", "kornia_rs", "numpy", "opencv-python-headless", "pillow",
            "pydantic")


def cpu_name(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name (the ``model name`` of Linux's ``cpuinfo``), else what ``platform`` knows of it."""
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _version(package: str) -> str | None:
    try:
        return version(package)
    except PackageNotFoundError:
        return None


def environment() -> dict:
    """The machine and software a run ran on, for the ``summary.json`` of each training stage and the
    ``results.json`` of ``filterkit eval`` and ``filterkit reproduce``."""
    return {
        "cpu": cpu_name(),
        "architecture": platform.machine(),
        "cpu_kernels": torch.backends.cpu.get_cpu_capability(),  # AVX2, AVX512, ...: which kernels torch runs
        "threads": torch.get_num_threads(),
        "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
    }


def describe(env: dict) -> str:
    """One line of :func:`environment`, for reports."""
    packages = ", ".join(f"{name} {v}" for name, v in env["packages"].items() if v is not None)
    gpu = f", {env['gpu']}" if env["gpu"] else ""
    return (f"{env['cpu']} ({env['architecture']}, {env['cpu_kernels']} kernels), {env['threads']} torch "
            f"threads{gpu}, Python {env['python']}; {packages}")
