"""Naming the machine a time was measured on, for Table IV and for every benchmark (one place for both)."""

from __future__ import annotations

import platform

import torch


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else what `platform` knows (e.g. 'x86_64')."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_name() -> str:
    """The device torch computes on: the CUDA device when present, else the CPU model; with torch's thread
    count and version, e.g. 'AMD EPYC 7B13, 1 torch threads, torch 2.13.0'."""
    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name(0)} (CUDA), torch {torch.__version__}"
    return f"{cpu_model()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}"
