"""Data and helpers shared by the clustering tests: three separated blobs and distances to them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import torch

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"

TRUE_CENTERS = [[0.0, 0.0, 0.0], [8.0, 8.0, 0.0], [0.0, 8.0, 8.0]]


def blobs(dtype=torch.float64, n_per=150, seed=0, spread=1.0, centers=None):
    g = torch.Generator().manual_seed(seed)
    true = torch.tensor(TRUE_CENTERS if centers is None else centers, dtype=torch.float64)
    Z = torch.cat(
        [
            c + spread * torch.randn(n_per, true.shape[1], generator=g, dtype=torch.float64)
            for c in true
        ]
    )
    return Z.to(dtype), true.to(dtype)


def standardise(Z):
    return (Z - Z.mean(0)) / Z.std(0)


def match_error(found, true):
    """Largest distance from a true centre to its nearest found centre."""
    return float(torch.cdist(true, found).min(1).values.max())


def weighted_max(Z, centers, weights):
    return float((torch.cdist(Z, centers) * weights).min(1).values.max())


def load_script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"_script_{name}", SCRIPTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module
