"""Fixtures of the clustering tests."""

from __future__ import annotations

import pytest

from ._data import blobs, standardise


@pytest.fixture
def Z():
    return standardise(blobs()[0])
