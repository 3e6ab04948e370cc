"""Which torch device a job computes on."""

from __future__ import annotations

import os

import torch


def pick_device(name: str) -> torch.device:
    """'auto' takes the GPU the scheduler gave this job (CUDA_VISIBLE_DEVICES), else the CPU.

    Under Slurm a job that was given no GPU gets the CPU even where the node's GPUs are visible
    (clusters without device constraints), so it never takes a GPU another job owns.
    """
    if name == "auto":
        if os.environ.get("SLURM_JOB_ID") and not os.environ.get("CUDA_VISIBLE_DEVICES"):
            return torch.device("cpu")
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
