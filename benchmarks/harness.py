"""Shared timing harness for every benchmark (STYLE.md rule 15: median ms, and the machine named).

Each benchmark prints its results with `report`, one `name: value unit` line each, plus the line from
`machine_description`, so numbers from different machines are never compared unawares.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

import numpy as np

from components.reports.machine import cpu_features, cpu_model

__all__ = ["BRIEF_FIT", "machine_description", "report", "time_call"]

BRIEF_FIT = {"epochs": 2, "closed_form_iterations": 1}
"""``selectors.vbll`` overrides for VBLL heads fitted only for their shape (either solver): scoring costs the
same whatever the fitted values, and with N_k < d the closed form would otherwise run to its cap."""


def machine_description() -> str:
    """One line naming the CPU model (`components.reports.machine.cpu_model`, as Table IV does) and its
    features (`cpu_features`: AVX2, AVX-512, bf16 instructions), the core count, the load, and the numpy
    and torch versions."""
    cpu = cpu_model()
    try:
        import torch

        torch_part = f"torch {torch.__version__} ({torch.get_num_threads()} threads)"
    except ImportError:
        torch_part = "torch not installed"
    try:
        one, five, fifteen = os.getloadavg()
        load = f"load {one:.2f} {five:.2f} {fifteen:.2f}"
    except OSError:
        load = "load unknown"
    return f"{cpu} ({cpu_features()}), {os.cpu_count()} cores, {load}, numpy {np.__version__}, {torch_part}"


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Time ``fn()`` ``repeats`` times after ``warmup`` untimed calls.

    Args:
        fn: the call to time, no arguments.
        repeats: timed calls, >= 1.
        warmup: untimed calls first, >= 0.

    Returns:
        A uniform map of statistics: wall-clock median_ms, mean_ms, min_ms, max_ms, std_ms; the median
        process CPU time median_cpu_ms (less disturbed by other processes on a shared machine, but it
        counts every thread of this process); and repeats.

    Raises:
        ValueError: if repeats < 1 or warmup < 0.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"need repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    for _ in range(warmup):
        fn()
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return {
        "median_ms": statistics.median(times),
        "median_cpu_ms": statistics.median(cpu),
        "mean_ms": statistics.fmean(times),
        "min_ms": min(times),
        "max_ms": max(times),
        "std_ms": statistics.pstdev(times),
        "repeats": float(repeats),
    }


def report(name: str, value: float, unit: str) -> None:
    """Print exactly ``name: value unit`` on one line (value with 4 significant digits)."""
    print(f"{name}: {value:.4g} {unit}", flush=True)
