from __future__ import annotations

import json
import os
from dataclasses import replace

import cv2
import numpy as np
import torch

from capture2mesh.neural.exposure import Exposure, exposure_matched_error
from capture2mesh.neural.train import train
from tests.neural.test_train import TINY


def test_the_gains_are_centred_on_the_mean_photo():
    exposure = Exposure(5, torch.device("cpu"))
    with torch.no_grad():
        exposure.log_gain.copy_(torch.randn(5, 3, generator=torch.Generator().manual_seed(0)) + 2.0)
    gains = exposure.gains()
    assert torch.allclose(gains.log().mean(0), torch.zeros(3), atol=1e-6)  # a common offset is no exposure change
    colour = torch.full((2, 3), 0.5)
    assert torch.allclose(exposure.expose(colour, torch.tensor([4, 1], dtype=torch.int32)), 0.5 * gains[[4, 1]])


def test_an_unseen_photo_takes_the_mean_gain_of_its_neighbours_in_capture_order():
    exposure = Exposure(3, torch.device("cpu"))
    with torch.no_grad():
        exposure.log_gain.copy_(torch.log(torch.tensor([[0.8] * 3, [1.0] * 3, [1.25] * 3])))
    order, trained = ["a", "b", "c", "d", "e", "f"], ["a", "c", "f"]
    gains = exposure.for_unseen(order, trained, ["b", "d", "e"])
    assert torch.allclose(gains[0], torch.tensor([0.9] * 3))  # between a and c
    assert torch.allclose(gains[1], torch.tensor([1.0] * 3))  # after c; e is unseen too
    assert torch.allclose(gains[2], torch.tensor([1.25] * 3))  # before f


def test_the_exposure_matched_error_forgives_a_photos_exposure_not_its_content():
    photo = torch.rand(8, 10, 3, generator=torch.Generator().manual_seed(1))
    darker = photo * torch.tensor([0.7, 0.8, 0.9])
    assert exposure_matched_error(darker, photo) < 1e-10 < ((darker - photo) ** 2).mean()
    assert exposure_matched_error(photo.flip(1), photo) > 0.01  # a wrong picture stays wrong


def test_a_darker_photo_learns_the_smallest_gain(unit_capture, tmp_path):
    capture = tmp_path / "capture"
    (capture / "images").mkdir(parents=True)
    (capture / "transforms.json").write_text((unit_capture / "transforms.json").read_text())
    frames = json.loads((unit_capture / "transforms.json").read_text())["frames"]
    darkened = frames[2]["file_path"]
    for name in os.listdir(unit_capture / "images"):
        image = cv2.imread(str(unit_capture / "images" / name))
        factor = 0.6 if f"images/{name}" == darkened else 1.0
        cv2.imwrite(str(capture / "images" / name), (image * factor).astype(np.uint8))
    (tmp_path / "run").mkdir()
    config = replace(TINY, steps=12, holdout_every=0, exposure_learning_rate=0.05)
    result = train(capture, tmp_path / "run", config, torch.device("cpu"))[1]
    brightness = {name: float(np.mean(gain)) for name, gain in result.exposure["exposure_gains"].items()}
    dark_name = os.path.splitext(os.path.basename(darkened))[0]
    assert min(brightness, key=brightness.get) == dark_name
    assert brightness[dark_name] < 0.9 and result.exposure["exposure_gain_range"][0] == round(brightness[dark_name], 3)
    (tmp_path / "plain").mkdir()
    plain = train(capture, tmp_path / "plain", replace(config, photo_exposure=False), torch.device("cpu"))[1]
    assert plain.exposure == {}
