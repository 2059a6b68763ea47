"""Fixtures of the identification tests."""

from __future__ import annotations

import pytest

from torchfuzzy import identify

from .ident_helpers import FULL, small_data


@pytest.fixture(scope="module")
def data():
    return small_data()


@pytest.fixture(scope="module")
def full_fit(data):
    return identify(*data, **FULL)
