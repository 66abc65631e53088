"""Timing a filter module by module (paper, appendix tables "Throughput, inference speed and number of learnable
parameters"): forward hooks around each module, exclusive times, CUDA-synchronised.

A module's time is *exclusive*: the time of the modules it calls is its children's, so a predict step's time is that
of its parameter-free compensation (the forward warp of ``ego``, the backward warp of ``object``) and the times add
up to the whole step. Hooks synchronise the device before reading the clock, which slows the run a little: the
total of the filter is therefore measured again without hooks.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
from torch import Tensor, nn

#: Names of the predict steps' compensations, by the step's registered name (others: ``<name>_compensation``).
COMPENSATION_NAMES = {"ego": "ego_motion_compensation", "object": "object_motion_compensation"}


def synchronizer(device: torch.device) -> Callable[[], None]:
    """A function that waits for the device's queued work (a no-op on the CPU)."""
    return (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)


class ModuleTimer:
    """Accumulates the exclusive forward time of named modules while installed (:meth:`install`).

    Args:
        modules: name -> module; a module may call others of the dict (their time is subtracted from its own).
        sync: called before every clock reading.
    """

    def __init__(self, modules: dict[str, nn.Module], sync: Callable[[], None]):
        self.modules, self.sync = modules, sync
        self.totals: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []

    def _enter(self, name: str) -> None:
        self.sync()
        self._stack.append([name, time.perf_counter(), 0.0])

    def _leave(self, name: str) -> None:
        self.sync()
        entered, start, children = self._stack.pop()
        assert entered == name, f"module timer out of order: left {name} inside {entered}"
        inclusive = time.perf_counter() - start
        self.totals[name] += inclusive - children
        if self._stack:
            self._stack[-1][2] += inclusive

    def reset(self) -> None:
        """Forgets the accumulated times."""
        self.totals.clear()

    @contextmanager
    def install(self) -> Iterator[ModuleTimer]:
        """Hooks the modules for the duration of the ``with`` block."""
        handles = []
        for name, module in self.modules.items():
            handles.append(module.register_forward_pre_hook(lambda *_, n=name: self._enter(n)))
            handles.append(module.register_forward_hook(lambda *_, n=name: self._leave(n)))
        try:
            yield self
        finally:
            for handle in handles:
                handle.remove()


def timed_modules(model: nn.Module, step_names: list[str]) -> dict[str, nn.Module]:
    """The modules of a filter to time: its paper modules and its predict steps (as their compensations).

    Args:
        model: the filter.
        step_names: the registered name of each of ``model.predict_steps``, in order.
    """
    modules = dict(model.paper_modules())
    for name, step in zip(step_names, model.predict_steps):
        modules[COMPENSATION_NAMES.get(name, f"{name}_compensation")] = step
    return modules


@torch.no_grad()
def run_filter(model: nn.Module, clip: Tensor, K: Tensor) -> None:
    """The filter online over a clip ``(1, T, 3, H, W)``, as at inference (no extra decoding)."""
    _, state = model.init(clip[:, 0], K)
    for t in range(1, clip.shape[1]):
        _, state = model.step(clip[:, t], K, state, decode_propagated=False, decode_ego=False)


@torch.no_grad()
def run_per_frame(model: nn.Module, clip: Tensor) -> None:
    """The per-frame baseline over a clip: image encoder and segmentation decoder on every frame."""
    for t in range(clip.shape[1]):
        features = model.encode(clip[:, t])
        model.decode_segmentation(features.h, features)


def median_ms_per_frame(run: Callable[[], None], frames: int, sync: Callable[[], None], *, repeats: int,
                        warmup: int) -> float:
    """Median over ``repeats`` runs (after ``warmup`` untimed ones) of a clip's wall time per frame, milliseconds."""
    for _ in range(warmup):
        run()
    times = []
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        run()
        sync()
        times.append((time.perf_counter() - start) * 1000.0 / frames)
    return statistics.median(times)


def module_ms_per_frame(timer: ModuleTimer, run: Callable[[], None], frames: int, *, repeats: int,
                        warmup: int) -> tuple[dict[str, float], float]:
    """Median over ``repeats`` hooked runs of each module's exclusive time per frame of the clip, milliseconds.

    Returns:
        ``(module name -> ms, ms outside every timed module)``, both per frame and the medians over the runs; a
        module the runs never entered (e.g. a pose head of a filter without an ego step) is left out.
    """
    with timer.install():
        for _ in range(warmup):
            run()
        per_run: dict[str, list[float]] = defaultdict(list)
        outside: list[float] = []
        for _ in range(repeats):
            timer.reset()
            timer.sync()
            start = time.perf_counter()
            run()
            timer.sync()
            total = time.perf_counter() - start
            for name, seconds in timer.totals.items():
                per_run[name].append(seconds * 1000.0 / frames)
            outside.append((total - sum(timer.totals.values())) * 1000.0 / frames)
    return {name: statistics.median(values) for name, values in per_run.items()}, statistics.median(outside)
