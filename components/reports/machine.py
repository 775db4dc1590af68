"""Naming the machine a time was measured on, for Table IV and for every benchmark (one place for both)."""

from __future__ import annotations

import platform

import torch

from components.models.train import cpu_flags

FEATURE_NAMES = (
    ("avx2", "AVX2"),
    ("avx512f", "AVX-512"),
    ("avx512_bf16", "AVX512-BF16"),
    ("amx_bf16", "AMX-BF16"),
)
"""The /proc/cpuinfo flags that decide this project's speed (vector width; native bf16 for training), with
the names the benchmarks print."""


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


def cpu_features(cpuinfo: str | None = None) -> str:
    """The FEATURE_NAMES the CPU has, e.g. 'AVX2, AVX-512, AVX512-BF16, no AMX-BF16': the same model name
    covers machines with and without AVX-512 (both 2-core 'AMD EPYC' VMs of this project), and bf16
    training is 24 x slower without bf16 instructions, so every benchmark line names them.

    Args:
        cpuinfo: the text of /proc/cpuinfo (read from the file when None).
    """
    flags = cpu_flags(cpuinfo)
    return ", ".join(name if flag in flags else f"no {name}" for flag, name in FEATURE_NAMES)
