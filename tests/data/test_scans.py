import numpy as np
import pytest
import torch

from phrit.data.scans import ScanDataModule, ScanDataset
from phrit.formats.mano_model import load_mano_model
from phrit.formats.mano_scans import list_mano_scans, read_registration
from phrit.geometry import closest_points_on_mesh


@pytest.fixture(scope="module")
def dataset(tiny_world):
    return ScanDataset(
        tiny_world / "scans",
        "train",
        tiny_world / "mano" / "MANO_RIGHT.pkl",
        num_surface=300,
        num_off_surface=200,
    )


def test_sample_layout(dataset):
    s = dataset[0]
    assert s["surface_points"].shape == (300, 3) and s["surface_normals"].shape == (300, 3)
    assert s["off_points"].shape == (200, 3)
    assert s["surface_parts"].dtype == torch.int64
    assert 0 <= int(s["surface_parts"].min()) and int(s["surface_parts"].max()) <= 15
    assert s["registration"].shape == (778, 3) and s["keypoints"].shape == (21, 3)
    np.testing.assert_allclose(s["surface_normals"].norm(dim=1).numpy(), 1.0, atol=1e-5)


def test_surface_points_lie_on_the_scan(dataset):
    s = dataset[1]
    scan = dataset.scans[1]
    d, _, _ = closest_points_on_mesh(s["surface_points"].numpy(), scan.vertices, scan.faces)
    assert d.max() < 1e-6


def test_parts_are_those_of_the_nearest_registration_vertex(dataset):
    s = dataset[0]
    reg = s["registration"].numpy().astype(np.float64)
    p = s["surface_points"].numpy()
    nearest = np.argmin(((p[:, None] - reg[None]) ** 2).sum(-1), axis=1)
    expected = np.asarray(dataset.model.weights).argmax(1)[nearest]
    np.testing.assert_array_equal(s["surface_parts"].numpy(), expected)


def test_keypoints_are_the_registration_joints_and_tips(dataset, tiny_world):
    rec = list_mano_scans(tiny_world / "scans", "train")[2]
    reg = read_registration(rec.registration_path)
    model = load_mano_model(tiny_world / "mano" / "MANO_RIGHT.pkl")
    kp = dataset[2]["keypoints"].numpy()
    np.testing.assert_allclose(kp[0], reg.J_transformed[0], atol=1e-6)  # wrist
    np.testing.assert_allclose(kp[5], reg.J_transformed[1], atol=1e-6)  # index MCP = MANO index1
    np.testing.assert_allclose(kp[4], reg.v[model.tip_vertex_ids[0]], atol=1e-6)  # thumb tip


def test_identities_index_subjects(dataset):
    assert dataset.subjects == [1, 2]
    assert dataset.identities.tolist() == [0, 0, 1, 1]


def test_training_draws_differ_evaluation_draws_repeat(dataset):
    torch.manual_seed(0)
    a, b = dataset[0]["surface_points"], dataset[0]["surface_points"]
    assert not torch.equal(a, b)
    view = dataset.evaluation_view(seed=5)
    assert torch.equal(view[0]["surface_points"], view[0]["surface_points"])
    assert view.scans is dataset.scans  # shared, not re-read


def test_near_surface_points_are_near(dataset):
    ds = dataset.evaluation_view(seed=1)
    ds.near_surface_fraction = 1.0
    scan = ds.scans[0]
    d, _, _ = closest_points_on_mesh(ds[0]["off_points"].numpy(), scan.vertices, scan.faces)
    assert np.median(d) < 3 * ds.near_surface_std


def test_datamodule_batches(tiny_world):
    dm = ScanDataModule(
        str(tiny_world / "scans"),
        str(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        batch_size=2,
        num_val=2,
        num_surface=64,
        num_off_surface=32,
    )
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["surface_points"].shape == (2, 64, 3)
    assert len(dm.val_set) == 2
    dm.setup("test")
    assert len(dm.test_set) == 1


def test_evaluation_batches_carry_the_ground_truth(tiny_world):
    """Validation / test batches hold each scan (as read), its split and name; training batches
    do not; the datamodule tells the task its number of training subjects."""
    dm = ScanDataModule(
        str(tiny_world / "scans"),
        str(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        batch_size=2,
        num_val=2,
        num_surface=64,
        num_off_surface=32,
        test_splits=["train", "test"],
    )
    assert dm.task_arguments() == {"num_identities": 2}
    dm.setup("test")
    assert "scan_vertices" not in next(iter(dm.train_dataloader()))
    val = next(iter(dm.val_dataloader()))
    for b, i in enumerate(val["index"].tolist()):
        scan = dm.train_set.scans[i]
        assert val["scan_vertices"][b] is scan.vertices and val["scan_faces"][b] is scan.faces
        assert val["scan_normals"][b] is scan.normals
        assert val["split"][b] == "train"
        assert val["scan_name"][b] == dm.train_set.records[i].scan_path.name
    loaders = dm.test_dataloader()
    for split, loader in zip(dm.test_splits, loaders, strict=True):
        batch = next(iter(loader))
        ds = dm.test_sets[split]
        assert set(batch["split"]) == {split}
        i = int(batch["index"][0])
        np.testing.assert_array_equal(batch["scan_vertices"][0], ds.scans[i].vertices)
        np.testing.assert_array_equal(batch["registration"][0].numpy(), ds.registrations[i])


def test_collate_keeps_ragged_arrays_as_lists():
    from phrit.data.scans import collate_samples

    a = {"x": torch.zeros(2), "scan_vertices": np.zeros((3, 3)), "scan_faces": None, "split": "t"}
    b = {"x": torch.ones(2), "scan_vertices": np.ones((5, 3)), "scan_faces": None, "split": "t"}
    batch = collate_samples([a, b])
    assert batch["x"].shape == (2, 2) and batch["split"] == ["t", "t"]
    assert [v.shape for v in batch["scan_vertices"]] == [(3, 3), (5, 3)]
    assert batch["scan_faces"] == [None, None]


def test_missing_root_is_named(tmp_path, tiny_world):
    with pytest.raises(FileNotFoundError, match="handsOnly_SCANS"):
        ScanDataset(tmp_path, "train", tiny_world / "mano" / "MANO_RIGHT.pkl")


def test_the_data_config_instantiates_the_datamodule(tiny_world):
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from tests.helpers import CONF_DIR

    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        cfg = compose(
            overrides=[
                "+data=scans",
                f"data.root={tiny_world / 'scans'}",
                f"data.model_path={tiny_world / 'mano' / 'MANO_RIGHT.pkl'}",
                "data.num_surface=32",
                "data.num_off_surface=16",
            ],
        )
    dm = instantiate(cfg.data)
    dm.setup("fit")
    sample = dm.train_set[0]
    assert sample["surface_points"].shape == (32, 3)
    assert sample["off_points"].shape == (16, 3)  # the overrides reach the samples


def test_a_training_selection_keeps_the_scans_that_match_every_key(tiny_world):
    from phrit.data.scans import select_scans

    records = list_mano_scans(tiny_world / "scans", "train")
    assert {(r.subject, r.pose) for r in records} == {(1, 1), (1, 2), (2, 1), (2, 2)}
    assert [r.name for r in select_scans(records, {"subjects": [2]})] == ["02_01r", "02_02r"]
    assert [r.name for r in select_scans(records, {"poses": [2], "subjects": [1]})] == ["01_02r"]
    assert [r.name for r in select_scans(records, {"names": ["02_01r"]})] == ["02_01r"]
    assert select_scans(records, None) == records and select_scans(records, {}) == records


@pytest.mark.parametrize(
    ("selection", "message"),
    [
        ({"subject": [1]}, r"unknown key\(s\) \['subject'\]"),
        ({"subjects": [7]}, r"train_scans.subjects: \[7\] not among the scans"),
        ({"names": ["09_09r"]}, r"train_scans.names: \['09_09r'\] not among"),
        ({"subjects": 1}, "expected a list"),
        ({"poses": ["1"]}, "expected integer ids"),
        ({"subjects": [1], "names": ["02_01r"]}, "keeps no scan"),
    ],
)
def test_a_bad_training_selection_is_named(tiny_world, selection, message):
    from phrit.data.scans import select_scans

    records = list_mano_scans(tiny_world / "scans", "train")
    with pytest.raises(ValueError, match=message):
        select_scans(records, selection)


def test_the_datamodule_trains_on_the_selected_scans_only(tiny_world):
    """One scan selected: one shape code, and validation and the train test split are that
    scan; the test split is untouched."""
    dm = ScanDataModule(
        str(tiny_world / "scans"),
        str(tiny_world / "mano" / "MANO_RIGHT.pkl"),
        batch_size=2,
        num_val=4,
        num_surface=64,
        num_off_surface=32,
        test_splits=["train", "test"],
        train_scans={"names": ["02_02r"]},
    )
    assert dm.task_arguments() == {"num_identities": 1}
    dm.setup("test")
    assert [r.name for r in dm.train_set.records] == ["02_02r"]
    assert dm.train_set.identities.tolist() == [0]
    assert len(dm.val_set) == 1 and len(dm.test_sets["train"]) == 1
    assert len(dm.test_sets["test"]) == len(list_mano_scans(tiny_world / "scans", "test"))


def test_parts_drawn_by_weight_follow_the_nearest_registration_vertex_weights(tiny_world):
    """``part_assignment="weights"``: a point's part is one with weight on its nearest
    registration vertex, drawn in proportion to that weight (pooled over many draws, within
    five binomial standard deviations); the argmax assignment is unchanged by the option."""
    ds = ScanDataset(
        tiny_world / "scans",
        "train",
        tiny_world / "mano" / "MANO_RIGHT.pkl",
        num_surface=4000,
        num_off_surface=0,
        part_assignment="weights",
        deterministic=True,
    )
    weights = np.asarray(ds.model.weights)
    expected, counts = np.zeros(16), np.zeros(16)
    for i in range(len(ds)):
        s = ds[i]
        reg = s["registration"].numpy().astype(np.float64)
        p = s["surface_points"].numpy()
        nearest = np.argmin(((p[:, None] - reg[None]) ** 2).sum(-1), axis=1)
        parts = s["surface_parts"].numpy()
        assert (weights[nearest, parts] > 0).all()
        expected += weights[nearest].sum(0)
        counts += np.bincount(parts, minlength=16)
    n = counts.sum()
    share = expected / n
    sigma = np.sqrt(n * share * (1 - share))
    assert (np.abs(counts - expected) <= 5 * sigma + 1).all(), (counts, expected)
    # blending regions exist: some points get a part other than their vertex's largest weight
    argmax = ScanDataset(
        tiny_world / "scans",
        "train",
        tiny_world / "mano" / "MANO_RIGHT.pkl",
        num_surface=4000,
        num_off_surface=0,
        deterministic=True,
    )
    a, w = argmax[0], ds[0]
    assert torch.equal(a["surface_points"], w["surface_points"])
    assert (a["surface_parts"] != w["surface_parts"]).any()


def test_an_unknown_part_assignment_is_named(tiny_world):
    with pytest.raises(ValueError, match="part_assignment: expected one of"):
        ScanDataset(
            tiny_world / "scans",
            "train",
            tiny_world / "mano" / "MANO_RIGHT.pkl",
            part_assignment="nearest",
        )


def test_test_batches_carry_the_true_surfaces_of_a_world_and_none_for_real_scans(
    tiny_world, tmp_path
):
    """``truth_root="auto"``: the world's truth/<split>/<scan>.ply on the test sets only (not
    validation); scans without a world.json beside them (real data) get none; a missing truth
    file is named."""
    import shutil

    from phrit.data.scans import world_truth_root
    from phrit.formats.ply import read_ply

    args = dict(batch_size=2, num_val=1, num_surface=32, num_off_surface=8)
    root, model = str(tiny_world / "scans"), str(tiny_world / "mano" / "MANO_RIGHT.pkl")
    assert world_truth_root(root) == tiny_world / "truth"
    dm = ScanDataModule(root, model, test_splits=["train", "test"], truth_root="auto", **args)
    dm.setup("test")
    assert "truth_vertices" not in next(iter(dm.val_dataloader()))
    for split, loader in zip(dm.test_splits, dm.test_dataloader(), strict=True):
        batch = next(iter(loader))
        truth = read_ply(tiny_world / "truth" / split / batch["scan_name"][0])
        np.testing.assert_array_equal(batch["truth_vertices"][0], truth.vertices)
        np.testing.assert_array_equal(batch["truth_faces"][0], truth.faces)
    real = tmp_path / "real"
    shutil.copytree(tiny_world / "scans", real / "scans")  # no world.json: as the real archive
    assert world_truth_root(real / "scans") is None
    dm = ScanDataModule(str(real / "scans"), model, test_splits=["test"], truth_root="auto", **args)
    dm.setup("test")
    assert "truth_vertices" not in next(iter(dm.test_dataloader()[0]))
    dm = ScanDataModule(root, model, test_splits=["test"], truth_root=str(tmp_path), **args)
    dm.setup("test")
    with pytest.raises(FileNotFoundError, match=r"test/.*\.ply: no true surface for scan"):
        next(iter(dm.test_dataloader()[0]))


def test_the_test_split_can_come_from_another_root(tiny_world, tmp_path):
    """``test_root``: train on one world, test on another's test files (the scaling study);
    with ``truth_root="auto"`` each split's truths come from its own world."""
    import shutil

    other = tmp_path / "other"
    shutil.copytree(tiny_world, other)
    scan = next((other / "scans" / "handsOnly_testDataset_SCANS").glob("*.ply"))
    args = dict(batch_size=1, num_val=1, num_surface=16, num_off_surface=4, truth_root="auto")
    model = str(tiny_world / "mano" / "MANO_RIGHT.pkl")
    dm = ScanDataModule(
        str(tiny_world / "scans"),
        model,
        test_splits=["train", "test"],
        test_root=str(other / "scans"),
        **args,
    )
    dm.setup("test")
    assert (
        dm.test_sets["test"].root == other / "scans" and dm.train_set.root == tiny_world / "scans"
    )
    assert dm.test_sets["test"].records[0].scan_path == scan
    assert dm.test_sets["test"].truth_root == other / "truth"
    assert dm.test_sets["train"].truth_root == tiny_world / "truth"
