"""Weights back from an exported model (``train --init-from X.onnx``): the folded BatchNorms
are undone so that the network computes what the file computes, in eval and in training mode."""

from __future__ import annotations

import pytest
import torch

from _fixture import make_fixture
from wayfaster_train.config import TINY
from wayfaster_train.dataset import SampleSpec, TraversabilityDataset, load_recordings
from wayfaster_train.export import export_all
from wayfaster_train.model import build
from wayfaster_train.train import INPUTS
from wayfaster_train.unfuse import load_onnx, match_batch_norm


def outputs(net, batch, train: bool = False) -> torch.Tensor:
    net.train(train)
    with torch.no_grad():
        return net(*(batch[k] for k in INPUTS))[0]


@pytest.fixture(scope="module")
def exported_tiny(tmp_path_factory):
    """A fixture batch, the network that was exported, a fresh one, and the exported file."""
    tmp_path = tmp_path_factory.mktemp("unfuse")
    make_fixture(tmp_path / "data", recordings=1, seconds=3.0)
    ds = TraversabilityDataset(load_recordings(tmp_path / "data").recordings, SampleSpec.from_net_config(TINY))
    batch = torch.utils.data.default_collate([ds[i] for i in range(0, len(ds), max(1, len(ds) // 4))])
    exported = build(TINY, seed=0).eval()
    paths = export_all(exported, tmp_path / "out", "test")
    loaded = build(TINY, seed=7)
    return batch, exported, loaded, paths["full"]


def test_an_exported_model_loads_back_and_keeps_its_function_in_both_modes(exported_tiny):
    batch, exported, loaded, onnx_path = exported_tiny
    assert load_onnx(loaded, onnx_path) > 0
    want = outputs(exported, batch)
    assert torch.allclose(outputs(loaded, batch), want, atol=1e-5)
    used = match_batch_norm(loaded, [batch], lambda n, b: n(*(b[k] for k in INPUTS)))
    assert used == 1
    assert torch.allclose(outputs(loaded, batch), want, atol=1e-5)
    # In training mode each BatchNorm divides by the batch's own statistics: measured on this
    # batch, they are the ones it was set to, so the output is unchanged there too.
    loaded.frame.occupancy_dropout_p = 0.0
    assert torch.allclose(outputs(loaded, batch, train=True), want, atol=1e-4)


def test_a_file_of_another_network_is_refused_by_name(exported_tiny):
    onnx_path = exported_tiny[3]
    from wayfaster_train.config import preset

    other = build(preset("lite"), seed=0)
    with pytest.raises(ValueError, match="tiny.onnx"):
        load_onnx(other, onnx_path)
