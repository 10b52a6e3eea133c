from __future__ import annotations

import json

import torch

from capture2mesh.evaluation.psnr import _held_out_gains


def test_a_held_out_view_is_graded_at_the_exposure_its_training_gave_it(tmp_path):
    figures = {"exposure_gains": {"a": [0.8, 0.8, 0.8], "c": [1.0, 1.0, 1.0], "d": [1.25, 1.25, 1.25]}}
    (tmp_path / "manifest.json").write_text(json.dumps({"figures": figures}))
    gains = _held_out_gains(tmp_path, ["a", "b", "c", "d"], ["b"], torch.device("cpu"))
    assert torch.allclose(gains, torch.tensor([[0.9, 0.9, 0.9]]), atol=1e-3)  # between a and c


def test_a_model_trained_without_exposure_is_graded_as_it_renders(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"figures": {"psnr_holdout": 20.0}}))
    assert torch.equal(_held_out_gains(tmp_path, ["a", "b"], ["b"], torch.device("cpu")), torch.ones(1, 3))
