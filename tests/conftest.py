"""Shared fixtures: devices (CUDA skipped when absent), dtypes, and the DaISy data path."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchfuzzy import academic_example

PROJECT_ROOT = Path(__file__).resolve().parents[1]
DAISY = PROJECT_ROOT.parent / "shared" / "data" / "daisy"
ROBOT_ARM = DAISY / "robot_arm.txt"

DEVICES = [
    "cpu",
    pytest.param(
        "cuda",
        marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA is not available"),
    ),
]
DTYPES = [torch.float32, torch.float64]


@pytest.fixture(params=DEVICES)
def device(request: pytest.FixtureRequest) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=DTYPES, ids=["float32", "float64"])
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    return request.param


@pytest.fixture
def robot_arm_path() -> Path:
    if not ROBOT_ARM.is_file():
        pytest.skip(
            f"the DaISy robot-arm recording is not at {ROBOT_ARM} (it is not shipped with the "
            "project; see torchfuzzy.datasets.DAISY_ROBOT_ARM_HINT)"
        )
    return ROBOT_ARM


@pytest.fixture(scope="session")
def data_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny recording for command-line fits: 160 samples of the academic example, ``u,y``."""
    u, y, _ = academic_example(160, seed=1)
    path = tmp_path_factory.mktemp("data") / "academic160.csv"
    path.write_text("u,y\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(u.tolist(), y.tolist())))
    return path


@pytest.fixture
def ph_path() -> Path:
    path = DAISY / "pH.txt"
    if not path.is_file():
        pytest.skip(
            f"the DaISy pH recording is not at {path} (it is not shipped with the project: "
            "DaISy 96-014, see ../shared/data/daisy/pH.md beside a development checkout)"
        )
    return path

