"""``test_identities``: the world's test subjects drawn again from its config alone, as the
world draws them (what scripts/error_anatomy.py needs to rebuild a test hand's soft tissue)."""

import dataclasses

import numpy as np


def test_test_identities_are_the_worlds_test_subjects():
    from omegaconf import OmegaConf

    from phrit.world.generate import generate_world, test_identities, world_hand_models
    from tests.helpers import compose_world

    cfg = compose_world("/tmp/unused")
    world = generate_world(cfg, part="image_sets")
    as_json = OmegaConf.to_container(cfg, resolve=True)  # how world.json keeps it
    ids = test_identities(as_json)
    assert len(ids) == len(world.test_rest) == int(cfg.scans.test_subjects)
    true_model = world_hand_models(as_json)[1]
    for ident, (rest, keypoints) in zip(ids, world.test_rest, strict=True):
        v, k = true_model.shape(ident)
        np.testing.assert_array_equal(v, rest)
        np.testing.assert_array_equal(k, keypoints)
        # the soft-tissue field is a part of that shape: without it the surface moves
        bare = true_model.shape(dataclasses.replace(ident, fat_rms=0.0))[0]
        assert np.abs(bare - rest).max() > 1e-4
