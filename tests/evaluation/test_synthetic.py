from __future__ import annotations

import trimesh

from capture2mesh.evaluation.synthetic import grade


def test_the_ground_truth_grades_perfectly_and_a_floater_only_raises_noise(tiny_example):
    truth = trimesh.load(tiny_example / "object.ply", process=False)
    transforms = tiny_example / "transforms.json"  # "our" cameras = the true ones: identity alignment
    perfect = grade(truth, tiny_example, transforms)
    assert perfect["noise_percent"] < 0.5 and perfect["completeness_1pct"] > 0.99
    assert perfect["masked_chamfer_pct_diagonal"] < 0.15 and perfect["unmasked_chamfer_pct_diagonal"] < 0.15
    # the object stands on the ground: its underside is in no image, and is left out of the seen GT
    assert 0.5 < perfect["truth_seen_fraction"] < 0.99 and perfect["completeness_seen_1pct"] > 0.99

    floater = trimesh.creation.icosphere(subdivisions=3, radius=0.05 * perfect["diagonal"])
    beside = truth.bounds.mean(axis=0)
    beside[0] = truth.bounds[1][0] + 0.15 * perfect["diagonal"]
    floater.apply_translation(beside)  # next to the object: in every frame, outside the visual hull
    noisy = grade(trimesh.util.concatenate([truth, floater]), tiny_example, transforms)
    expected = 100 * len(floater.faces) / (len(truth.faces) + len(floater.faces))
    assert abs(noisy["noise_percent"] - perfect["noise_percent"] - expected) < 0.5
    assert abs(noisy["masked_chamfer_pct_diagonal"] - perfect["masked_chamfer_pct_diagonal"]) < 0.02
    assert noisy["unmasked_chamfer_pct_diagonal"] > perfect["unmasked_chamfer_pct_diagonal"]
