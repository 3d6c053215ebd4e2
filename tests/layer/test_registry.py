"""The allow-lists a checkpoint is checked against (phrit.layer.registry): the builders' current
dotted paths, and the old ones (before the package regroup) that older checkpoints carry."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from phrit.layer.model import HandModel
from phrit.layer.registry import (
    CORRESPONDENCE_BUILDERS,
    RENAMED_BUILDERS,
    check_correspondence,
    correspondence_builder,
)
from phrit.training import objectives


def test_the_allowed_builders_exist_at_their_current_paths():
    for name in CORRESPONDENCE_BUILDERS:
        module, attr = name.rsplit(".", 1)
        assert module == "phrit.training.objectives" and callable(getattr(objectives, attr))


def test_an_old_name_resolves_to_the_same_function_as_the_new_one():
    old = {"_target_": "phrit.objectives.vertex_correspondences", "_partial_": True}
    new = {"_target_": "phrit.training.objectives.vertex_correspondences", "_partial_": True}
    assert check_correspondence(old) == new["_target_"]
    assert correspondence_builder(old).func is objectives.vertex_correspondences
    assert correspondence_builder(old).func is correspondence_builder(new).func
    plus = {"_target_": "phrit.objectives.barycentric_correspondences", "factor": 3}
    built = correspondence_builder(plus)
    assert built.func is objectives.barycentric_correspondences and built.keywords == {"factor": 3}


def test_every_old_name_maps_to_an_allowed_one():
    assert set(RENAMED_BUILDERS.values()) == set(CORRESPONDENCE_BUILDERS)
    assert not set(RENAMED_BUILDERS) & set(CORRESPONDENCE_BUILDERS)


def test_a_name_outside_both_tables_is_refused():
    with pytest.raises(ValueError, match="not an allowed builder"):
        check_correspondence({"_target_": "phrit.objectives.fit_refnet_to_template"})
    with pytest.raises(ValueError, match="not an allowed builder"):
        check_correspondence({"_target_": ["phrit.objectives.vertex_correspondences"]})


def test_a_checkpoint_that_names_the_old_path_still_loads(trained_run, tmp_path):
    """A checkpoint written before the regroup (its E_mano builder named
    ``phrit.objectives.vertex_correspondences``) loads as the layer and as the task."""
    from phrit.tasks.hand_model import HandModelTask

    legit = Path(trained_run["log_dir"]) / "checkpoints" / "last.ckpt"
    ckpt = torch.load(legit, map_location="cpu", weights_only=True)
    assert ckpt["hyper_parameters"]["correspondence"]["_target_"] in CORRESPONDENCE_BUILDERS
    ckpt["hyper_parameters"]["correspondence"]["_target_"] = (
        "phrit.objectives.vertex_correspondences"
    )
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)
    layer = HandModel.from_checkpoint(old, resolution=24, cache=False)
    same = HandModel.from_checkpoint(legit, resolution=24, cache=False)
    assert torch.equal(layer.canonical_vertices, same.canonical_vertices)
    task = HandModelTask.load_from_checkpoint(old, map_location="cpu", weights_only=True)
    assert task.hparams["correspondence"]["_target_"] == "phrit.objectives.vertex_correspondences"
