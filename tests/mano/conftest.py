"""Fixtures of the MANO-layer tests: the small synthetic MANO-format model and its float64 layer."""

from __future__ import annotations

import pytest
import torch

from phrit.mano import ManoLayer
from tests.helpers import make_model


@pytest.fixture(scope="module")
def model():
    return make_model()


@pytest.fixture(scope="module")
def layer64(model):
    return ManoLayer(model, flat_hand_mean=False, dtype=torch.float64)
