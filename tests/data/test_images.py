"""The image datamodule on the tiny world: crops whose camera matches their pixels."""

import numpy as np
import pytest
import torch

from phrit.data.images import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Augmentation,
    DHMImages,
    FreiHANDImages,
    ImageDataModule,
    crop_camera,
    warp,
)


def on_mask(item, key="mask"):
    m = item[key][0].numpy() > 0.5
    ij = np.round(item["keypoints_2d"].numpy()).astype(int)
    S = m.shape[0]
    ok = ((ij >= 0) & (ij < S)).all(1)
    hit = np.zeros(len(ij), bool)
    hit[ok] = m[ij[ok, 1], ij[ok, 0]]
    return hit


def test_warp_by_the_identity_is_the_image():
    img = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    np.testing.assert_array_equal(warp(img, np.eye(3), 16), img[:16, :16])
    shifted = warp(img, np.array([[1.0, 0, -3], [0, 1, -2], [0, 0, 1]]), 10)
    np.testing.assert_array_equal(shifted, img[2:12, 3:13])


def test_crop_camera_frames_the_points():
    K = np.array([[500.0, 0, 100], [0, 480, 90], [0, 0, 1]])
    pts = np.array([[40.0, 50], [160, 130], [90, 70]])
    Kc, R = crop_camera(K, pts, 64, 1.0)
    np.testing.assert_array_equal(R, np.eye(3))
    rays = np.linalg.solve(K, np.c_[pts, np.ones(3)].T).T
    uv = rays @ Kc.T
    uv = uv[:, :2] / uv[:, 2:]
    side = (uv.max(0) - uv.min(0)).max()
    assert side == pytest.approx(64.0)
    np.testing.assert_allclose((uv.max(0) + uv.min(0)) / 2, [31.5, 31.5], atol=1e-9)


@pytest.fixture(scope="module")
def freihand_root(tiny_world):
    return tiny_world / "freihand"


def test_freihand_splits_and_items(freihand_root):
    dm = ImageDataModule("freihand", str(freihand_root), crop_size=48, batch_size=2, val_samples=1)
    dm.setup()
    assert len(dm.sets["train"]) == 2  # 1 sample x the 2 versions the tiny world has
    assert dm.sets["train"].versions == ["gs", "sample"]
    assert len(dm.sets["val"]) == 1 and len(dm.sets["test"]) == 1
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (2, 3, 48, 48) and batch["image"].dtype == torch.float32
    assert batch["K"].shape == (2, 3, 3) and batch["keypoints"].shape == (2, 21, 3)
    assert batch["vertices"].shape[2] == 3 and batch["mask"].shape == (2, 1, 48, 48)
    test = dm.sets["test"][0]
    assert "mask" not in test and test["keypoints"].shape == (21, 3)
    # the crop's K projects the crop's keypoints to keypoints_2d
    for item in (dm.sets["train"][0], test):
        p = item["keypoints"].double() @ item["K"].double().T
        np.testing.assert_allclose(item["keypoints_2d"], p[:, :2] / p[:, 2:], atol=1e-3)
        assert (item["keypoints_2d"] > -1).all() and (item["keypoints_2d"] < 49).all()


def test_keypoints_land_on_the_mask_under_augmentation(freihand_root):
    plain = FreiHANDImages(freihand_root, "training", size=64)
    aug = FreiHANDImages(
        freihand_root,
        "training",
        size=64,
        seed=3,
        augment=Augmentation((0.8, 1.2), 40.0, 0.1, 0.3, 0.5),
    )
    hits = [on_mask(ds[i]) for ds in (plain, aug) for i in range(len(ds))]
    assert np.mean(hits) >= 0.85


def test_flip_mirrors_image_and_targets_and_toggles_the_side(freihand_root):
    """Sample 0 of the tiny world is a right hand, sample 1 a left one (training_is_left.json):
    a flip makes the right hand a left one and the left hand a right one."""
    plain = FreiHANDImages(freihand_root, "training", size=40)
    flipped = FreiHANDImages(freihand_root, "training", size=40, augment=Augmentation(flip=1.0))
    assert [plain[i]["is_left"] for i in range(len(plain))] == [False, True]
    assert [flipped[i]["is_left"] for i in range(len(plain))] == [True, False]
    a, b = plain[1], flipped[1]
    np.testing.assert_allclose(b["image"].numpy(), a["image"].numpy()[:, :, ::-1], atol=1e-6)
    np.testing.assert_allclose(b["keypoints"], a["keypoints"] * torch.tensor([-1.0, 1, 1]))
    np.testing.assert_allclose(b["keypoints_2d"][:, 0], 39 - a["keypoints_2d"][:, 0], atol=1e-3)
    np.testing.assert_allclose(b["vertices"], a["vertices"] * torch.tensor([-1.0, 1, 1]))


def test_rotation_turns_the_targets_about_the_optical_axis(freihand_root):
    plain = FreiHANDImages(freihand_root, "training", size=40)
    turned = FreiHANDImages(freihand_root, "training", size=40, augment=Augmentation(rotation=45.0))
    a, b = plain[0], turned[0]
    R = b["R"].double()
    assert abs(torch.acos((torch.trace(R) - 1) / 2)) > 1e-3
    np.testing.assert_allclose(b["keypoints"], a["keypoints"].double() @ R.T, atol=1e-5)
    np.testing.assert_allclose(b["keypoints"][:, 2], a["keypoints"][:, 2], atol=1e-6)


def test_colour_jitter_and_normalisation(freihand_root):
    plain = FreiHANDImages(freihand_root, "training", size=32)[0]["image"].numpy()
    rgb = plain.transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN
    assert rgb.min() >= -1e-5 and rgb.max() <= 1 + 1e-5
    jit = FreiHANDImages(freihand_root, "training", size=32, augment=Augmentation(color=0.5))
    assert not np.allclose(jit[0]["image"].numpy(), plain)


def test_dhm_splits_depth_and_keypoints(tiny_world):
    dm = ImageDataModule("dhm", str(tiny_world / "dhm"), crop_size=48, batch_size=2)
    dm.setup()
    assert len(dm.sets["train"]) == 2 and len(dm.sets["val"]) == 2 and len(dm.sets["test"]) == 2
    assert set(dm.sets["train"].sequences).isdisjoint(dm.sets["val"].sequences)
    hits, depth_err = [], []
    for name in ("train", "val", "test"):
        for item in dm.sets[name]:
            hits.append(on_mask(item))
            d = item["depth"][0].numpy()
            ij = np.round(item["keypoints_2d"].numpy()).astype(int)
            tips = [4, 8, 12, 16, 20]
            for t in tips:
                u, v = ij[t]
                if 0 <= u < 48 and 0 <= v < 48 and d[v, u] > 0:
                    depth_err.append(abs(d[v, u] - float(item["keypoints"][t, 2])))
    assert np.mean(hits) >= 0.85
    assert len(depth_err) >= 5 and np.median(depth_err) < 0.01  # tips lie on the surface
    batch = next(iter(dm.test_dataloader()))
    assert batch["depth"].shape == (2, 1, 48, 48) and batch["frame"].shape == (2,)


def test_bad_configuration_is_named(tiny_world, tmp_path):
    with pytest.raises(ValueError, match="data.dataset"):
        ImageDataModule("ho3d", str(tiny_world))
    with pytest.raises(FileNotFoundError, match="data.root") as err:
        ImageDataModule("freihand", str(tmp_path / "missing"))
    assert "make data-images" not in str(err.value)  # not an open hand world
    (tmp_path / "world.json").write_text("{}")  # an open hand world without its image sets
    with pytest.raises(FileNotFoundError, match=r"not built: make data-images\)$"):
        ImageDataModule("freihand", str(tmp_path / "freihand"))
    with pytest.raises(ValueError, match="versions"):
        FreiHANDImages(tiny_world / "freihand", "training", versions=("rgb",))
    import shutil

    (tmp_path / "annotations").mkdir()
    shutil.copy(tiny_world / "dhm" / "annotations" / "KRT_512", tmp_path / "annotations")
    with pytest.raises(FileNotFoundError, match="DHM train images not found"):
        DHMImages(tmp_path, 1, "train")


def test_the_hydra_config_instantiates(tiny_world):
    from pathlib import Path

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    conf = Path(__file__).resolve().parents[2] / "conf" / "data" / "images.yaml"
    cfg = OmegaConf.load(conf)
    cfg.root = str(tiny_world / "dhm")
    cfg.dataset = "dhm"
    dm = instantiate(cfg)
    dm.setup()
    assert isinstance(dm, ImageDataModule) and dm.augment.flip == 0.5
    assert dm.sets["train"].augment.rotation == 30.0 and dm.sets["test"].augment is None


def test_dhm_frames_with_missing_keypoints_are_masked(tiny_world, tmp_path):
    import shutil

    from phrit.formats.dhm import (
        DHM_PTS_TO_OPENPOSE,
        dhm_keypoints_path,
        read_dhm_keypoints,
        write_dhm_keypoints,
    )

    root = tmp_path / "dhm"
    shutil.copytree(tiny_world / "dhm", root)
    path = dhm_keypoints_path(root, 1, 2)
    kp = read_dhm_keypoints(path)
    valid = kp.valid[:21].copy()
    valid[DHM_PTS_TO_OPENPOSE[8]] = False  # the index tip
    write_dhm_keypoints(path, kp.coords[:21], valid)
    full = DHMImages(tiny_world / "dhm", 1, "test", size=32)[0]
    item = DHMImages(root, 1, "test", size=32)[0]
    assert full["keypoint_valid"].all()
    assert item["keypoint_valid"].sum() == 20 and not item["keypoint_valid"][8]
    ok = item["keypoint_valid"]
    # the crop now frames the 20 others only; their 3D positions are unchanged
    np.testing.assert_allclose(item["keypoints"][ok], full["keypoints"][ok], atol=1e-6)
