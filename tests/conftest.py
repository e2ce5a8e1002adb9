"""Shared test settings."""

from __future__ import annotations

import os

import matplotlib
import torch

# Small networks on a shared 2-core machine: one intra-op thread is faster and never oversubscribes.
torch.set_num_threads(1)
matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")
