"""The image sets that `make data` writes: FreiHAND and DHM layouts read back by the readers,
keypoints projected with the stored cameras land on the rendered hands."""

import json

import numpy as np
import pytest
from PIL import Image

from phrit.formats.dhm import (
    DHM_PTS_TO_OPENPOSE,
    dhm_krt_path,
    dhm_scan_path,
    list_dhm_keypoint_frames,
    read_dhm_depth,
    read_dhm_keypoints,
    read_dhm_scan,
    read_krt,
)
from phrit.formats.freihand import read_freihand
from phrit.imaging.renderer import egl_available


def load(path):
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def keypoints_on(mask, uv):
    ij = np.round(uv).astype(int)
    h, w = mask.shape
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    hit = np.zeros(len(uv), bool)
    hit[inside] = mask[ij[inside, 1], ij[inside, 0]]
    return hit


def test_freihand_layout_reads_back_with_images(tiny_world):
    root = tiny_world / "freihand"
    train = read_freihand(root, "training", check_images=True)
    ev = read_freihand(root, "evaluation", check_images=True)
    assert len(train) == 2 and len(ev) == 1
    stats = json.loads((tiny_world / "world.json").read_text())["stats"]["images"]
    assert stats["freihand"]["training"] == {"samples": 2, "images": 4, "left": 1}
    for i in range(len(train)):
        for version in ("gs", "sample"):
            img = load(train.image_path(i, version))
            assert img.shape == (64, 64, 3) and img.std() > 5
        assert load(train.mask_path(i)).shape == (64, 64, 3)
    assert not train.image_path(0, "hom").exists()  # only the configured versions
    assert not np.array_equal(load(train.image_path(0, "gs")), load(train.image_path(0, "sample")))
    # the per-sample intrinsics frame the hand: every keypoint inside the crop
    for data in (train, ev):
        uv = np.einsum("nij,nkj->nki", data.K, data.xyz)
        uv = uv[..., :2] / uv[..., 2:]
        assert (uv > -2).all() and (uv < 66).all()


def test_keypoints_projected_with_K_land_on_the_mask(tiny_world):
    data = read_freihand(tiny_world / "freihand", "training")
    hits = []
    for i in range(len(data)):
        mask = load(data.mask_path(i))[..., 0] > 127
        assert 0.03 < mask.mean() < 0.8
        uv = data.xyz[i] @ data.K[i].T
        hits.append(keypoints_on(mask, uv[:, :2] / uv[:, 2:]))
    # the gs mask has no occluders; a keypoint can still hide behind the forearm or fall on
    # the mask's edge (JPEG, anti-aliasing)
    assert np.mean(hits) >= 0.85


def chirality(xyz):
    """(N,) sign of det[index MCP, pinky MCP, thumb CMC] about the wrist: one sign for right
    hands, the other for their mirror images."""
    w = xyz[:, :1]
    return np.sign(np.linalg.det(np.stack([xyz[:, 5], xyz[:, 17], xyz[:, 2]], 1) - w))


def test_left_hands_are_rendered_mirrored_with_their_keypoints_on_the_mask(tiny_world):
    """Every other training sample is a left hand (world.freihand.left_share 0.5): stored in
    training_is_left.json, its annotations mirrored (opposite chirality to the right hands),
    and its keypoints, projected with the stored K, on its rendered mask."""
    data = read_freihand(tiny_world / "freihand", "training")
    np.testing.assert_array_equal(data.is_left, [False, True])
    assert not read_freihand(tiny_world / "freihand", "evaluation").is_left.any()
    sides = chirality(data.xyz)
    assert sides[0] != sides[1] and sides[0] != 0
    # the MANO-format vertices are the mirrored fit too: same chirality as the keypoints'
    for i in (0, 1):  # (a right hand's fit would lie centimetres off a mirrored fingertip)
        assert np.linalg.norm(data.verts[i] - data.xyz[i, 8], axis=1).min() < 0.01
    mask = load(data.mask_path(1))[..., 0] > 127
    uv = data.xyz[1] @ data.K[1].T
    hit = keypoints_on(mask, uv[:, :2] / uv[:, 2:])
    assert hit.mean() >= 0.85
    # the rendered hand is the stored (mirrored) one: its projected MANO vertices fall on it
    uvv = data.verts[1] @ data.K[1].T
    ij = np.round(uvv[:, :2] / uvv[:, 2:]).astype(int)
    ok = ((ij >= 0) & (ij < mask.shape[0])).all(1)
    assert ok.mean() > 0.98
    assert mask[ij[ok, 1], ij[ok, 0]].mean() > 0.85


def test_rendered_silhouette_contains_the_projected_keypoints(tiny_world):
    """Without forearm or occluders, the keypoints (inside the true surface) project onto it."""
    from phrit.formats.ply import read_ply
    from phrit.imaging.backgrounds import Backgrounds
    from phrit.imaging.renderer import Camera, make_renderer
    from phrit.imaging.scene import ImageStyle, render_hand_image
    from phrit.world.images import crop_intrinsics

    hits = []
    renderer = make_renderer("auto")
    for split in ("train", "test"):
        keypoints = json.loads((tiny_world / "truth" / f"{split}_keypoints.json").read_text())
        for stem, kp in keypoints.items():
            kp = np.asarray(kp) + [0, 0, 0.5]
            mesh = read_ply(tiny_world / "truth" / split / f"{stem}.ply")
            v = mesh.vertices + [0, 0, 0.5]
            K = crop_intrinsics(np.concatenate([v, kp]), 96, 0.8, np.zeros(2))
            img = render_hand_image(
                renderer,
                Backgrounds([]),
                v,
                mesh.faces,
                np.full((len(v), 3), 0.6),
                kp,
                Camera(K, 96, 96),
                ImageStyle("plain", 0.0, 0.0, forearm=False),
                np.random.default_rng(0),
            )
            uv = kp @ K.T
            hits.append(keypoints_on(img.silhouette, uv[:, :2] / uv[:, 2:]))
    assert len(hits) == 5 and np.mean(hits) >= 0.98


def test_dhm_layout_cameras_keypoints_scans_images_depth(tiny_world):
    root = tiny_world / "dhm"
    cams = read_krt(dhm_krt_path(root))
    assert len(cams) == 2
    frames = list_dhm_keypoint_frames(root, 1)
    assert frames == [0, 1, 2]
    images = sorted((root / "images" / "subject_1").glob("*/*/cam*/image*.jpg"))
    assert len(images) == 6
    splits = {p.relative_to(root / "images" / "subject_1").parts[0] for p in images}
    assert splits == {"train", "test"}
    poses = {
        split: {p.parts[-3] for p in images if f"/{split}/" in str(p)}
        for split in ("train", "test")
    }
    assert not poses["train"] & poses["test"]  # split by pose
    fractions = []
    for path in images:
        frame = int(path.stem[-4:])
        cam = path.parent.name[3:]
        img = load(path)
        depth = read_dhm_depth(
            root / "depthmaps" / path.relative_to(root / "images").parent / f"depth{frame:04d}.png"
        )
        assert img.shape == (72, 96, 3) and depth.shape == (72, 96)
        kp = read_dhm_keypoints(
            root / "annotations" / "keypoints" / "subject_1" / f"keypoints{frame:04d}.pts"
        )
        xyz, valid = kp.right_openpose()
        assert valid.all()
        uv, z = cams.project(xyz, cam)
        fractions.append(keypoints_on(depth > 0, uv).mean())
        # depth = camera z of the scan's surface: compare with the projected scan points
        scan = read_dhm_scan(dhm_scan_path(root, 1, frame)).vertices
        suv, sz = cams.project(scan, cam)
        ij = np.round(suv).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < 96) & (ij[:, 1] >= 0) & (ij[:, 1] < 72)
        front = np.full(depth.shape, np.inf)
        np.minimum.at(front, (ij[ok, 1], ij[ok, 0]), sz[ok])
        both = (depth > 0) & np.isfinite(front)
        assert both.sum() > 20
        assert np.median(np.abs(depth[both] - front[both])) < 0.003
        assert 0.2 < np.median(z) < 2.0
    assert np.mean(fractions) >= 0.9
    assert DHM_PTS_TO_OPENPOSE.shape == (21,)


def test_make_data_draws_the_image_contact_sheet(tiny_world, tmp_path):
    from phrit.world.images import write_image_contact_sheet

    sheet = load(tiny_world / "images_contact_sheet.png")
    # rows: FreiHAND gs and sample, evaluation (with keypoints), DHM views; 128-pixel tiles
    assert sheet.shape == (4 * 128, 2 * 128, 3)
    assert sheet.std() > 20
    with pytest.raises(FileNotFoundError, match="no FreiHAND or DHM images"):
        write_image_contact_sheet(tmp_path, tmp_path / "s.png")


@pytest.fixture(scope="module")
def small_world():
    """Three true hands (refined once, the second mirrored into a left hand) in front of the
    camera, as a world's FreiHAND samples."""
    from phrit.world.generate import HandSample, mirror_sample
    from phrit.world.template import load_webxr_hand
    from phrit.world.true_hand import TrueHandModel

    tm = TrueHandModel(load_webxr_hand(), refine_iterations=1)
    rng = np.random.default_rng(0)
    samples = []
    for i in range(3):
        v = tm.rest_vertices + [0.0, 0.0, 0.5 + 0.05 * i]
        kp = tm.template.keypoints + [0.0, 0.0, 0.5 + 0.05 * i]
        reg = {
            "pose": rng.normal(size=48),
            "betas": np.zeros(10),
            "trans": np.zeros(3),
            "v": v[:100],
        }
        samples.append(HandSample(i % 2, i, v, kp, np.zeros(48), np.zeros(3), reg))
    mirror_sample(samples[1])  # a left hand: rendered with reversed faces

    class World:
        true_model = image_model = tm
        freihand = {"training": samples, "evaluation": samples[:1]}

    return World


SMALL_CFG = {
    "images": {
        "freihand": {
            "image_size": 48,
            "versions": ["gs", "auto"],
            "fill": [0.6, 0.8],
            "shift": 0.05,
            "jpeg_quality": [70, 90],
        }
    }
}


def test_worker_processes_write_the_same_files(small_world, tmp_path, monkeypatch):
    """images.workers > 1 renders in spawned processes: same seeds, byte-identical files."""
    from omegaconf import DictConfig

    import phrit.world.images as images
    from phrit.world.images import _Painter, write_freihand_images

    World = small_world
    cfg = DictConfig(SMALL_CFG)
    small = _Painter(
        {"freihand": World.image_model},
        DictConfig({"renderer": "auto", "samples": 4, "seed": 0, "workers": 2}),
    )
    write_freihand_images(World, cfg, small, tmp_path / "small")
    assert small._pool is None  # too few images to start workers
    monkeypatch.setattr(images, "MIN_PARALLEL_IMAGES", 0)
    out = {}
    for workers in (1, 2):
        painter = _Painter(
            {"freihand": World.image_model},
            DictConfig({"renderer": "auto", "samples": 4, "seed": 0, "workers": workers}),
        )
        counts = write_freihand_images(World, cfg, painter, tmp_path / str(workers))
        assert (painter._pool is not None) == (workers == 2)
        painter.close()
        assert counts["training"] == {"samples": 3, "images": 6, "left": 1}
        out[workers] = {
            p.relative_to(tmp_path / str(workers)): p.read_bytes()
            for p in sorted((tmp_path / str(workers)).rglob("*.jpg"))
        }
    assert len(out[1]) == 6 + 3 + 1  # images, masks, evaluation
    assert out[1] == out[2]


@pytest.mark.skipif(not egl_available(), reason="no EGL context here")
def test_the_ray_casting_fallback_renders_the_same_hands(small_world, tmp_path):
    from omegaconf import DictConfig

    from phrit.world.images import _Painter, write_freihand_images

    masks = {}
    for backend in ("gl", "ray"):
        painter = _Painter(
            {"freihand": small_world.image_model},
            DictConfig({"renderer": backend, "samples": 1, "seed": 0, "workers": 1}),
        )
        assert painter.renderer.name == backend
        write_freihand_images(small_world, DictConfig(SMALL_CFG), painter, tmp_path / backend)
        files = sorted((tmp_path / backend / "training" / "mask").glob("*.jpg"))
        masks[backend] = np.stack([load(p)[..., 0] > 127 for p in files])
    gl, ray = masks["gl"], masks["ray"]
    assert gl.shape == (3, 48, 48) and gl.sum() > 300
    assert (gl & ray).sum() / (gl | ray).sum() > 0.97
