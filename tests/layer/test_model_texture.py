"""HandModel's texture layout and textured export (HandModel.texture_layout, export(texture=))."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from phrit.layer.model import HandModel
from phrit.layer.skeleton import mirror_keypoints
from phrit.layer.texture import checkerboard, template_uv, write_png
from tests.helpers import small_network


@pytest.fixture(scope="module")
def layer(tiny_world):
    torch.manual_seed(0)
    return HandModel.from_network(small_network(tiny_world), resolution=40, node_resolution=None)


def test_layout_of_the_template_mesh_reproduces_the_template_uvs(tiny_world):
    """A layer whose canonical mesh is the template itself: each output face is the template
    face and its corners get exactly the template's corner UVs."""
    net = small_network(tiny_world)
    tv, tf = net.template_vertices.double().numpy(), net.template_faces.numpy()
    layer = HandModel(net, tv, tf, node_resolution=None)
    layout = layer.texture_layout()
    tuv = template_uv(tv, tf)
    np.testing.assert_array_equal(layout.vertex[layout.faces], tf)
    np.testing.assert_allclose(layout.uv[layout.faces], tuv.uv, atol=1e-6)


@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_export_textured_right_and_left_hands(layer, tmp_path, suffix):
    """A left hand (the mirror image of the right one's skeleton) comes out as the right
    hand's mirror image: the same volume, positive (outward normals), the same texture."""
    img = checkerboard(64, 8)
    volumes = {}
    for left in (False, True):
        with torch.no_grad():
            kp = mirror_keypoints(layer.rest_keypoints) if left else layer.rest_keypoints
            out = layer(kp, is_left=left, sanity_checks=False)
        path = tmp_path / f"{'left' if left else 'right'}{suffix}"
        assert layer.export(path, out.vertices, is_left=left, texture=img) == path
        back = trimesh.load(path, force="mesh", process=False)
        assert isinstance(back.visual, trimesh.visual.TextureVisuals)
        assert back.visual.uv.shape == (len(back.vertices), 2)
        mat = back.visual.material
        image = mat.image if suffix == ".obj" else mat.baseColorTexture
        assert image.size == (64, 64)
        v = out.vertices.numpy()
        np.testing.assert_allclose(back.bounds, [v.min(0), v.max(0)], atol=1e-6)
        volumes[left] = back.volume  # signed: positive for outward normals
    assert volumes[False] > 0 and volumes[True] > 0
    assert volumes[True] == pytest.approx(volumes[False], rel=1e-5)


def test_export_same_uvs_for_both_sides(layer):
    layout = layer.texture_layout()
    right, fr = layout.mesh(np.zeros((layer.num_vertices, 3)))
    _, fl = layout.mesh(np.zeros((layer.num_vertices, 3)), is_left=True)
    np.testing.assert_array_equal(fl, fr[:, ::-1])
    assert layer.texture_layout() is layout  # built once


def test_export_names_a_bad_texture(layer, tmp_path):
    with torch.no_grad():
        v = layer(layer.rest_keypoints, sanity_checks=False).vertices
    with pytest.raises(FileNotFoundError, match=r"texture image not found: .*missing\.png"):
        layer.export(tmp_path / "h.obj", v, texture=tmp_path / "missing.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(ValueError, match=r"texture .*bad\.png: not a readable image"):
        layer.export(tmp_path / "h.glb", v, texture=bad)
    assert not (tmp_path / "h.obj").exists() and not (tmp_path / "h.glb").exists()
    write_png(tmp_path / "ok.png", checkerboard(16, 4))
    layer.export(tmp_path / "h.obj", v, texture=tmp_path / "ok.png")
    assert {p.name for p in tmp_path.glob("h.*")} == {"h.obj", "h.mtl", "h.png"}


def _linear_colours(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """RGB linear in position over the box [lo, hi] (0..255 float), alpha 255."""
    rgb = 255.0 * (points - lo) / (hi - lo)
    return np.concatenate([rgb, np.full((len(points), 1), 255.0)], axis=1)


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_export_vertex_colours_of_a_registered_mesh(layer, tmp_path, suffix):
    """A coloured mesh in the template's topology whose colour is linear in its position: each
    output vertex gets the colour at its template location (barycentric blend of a linear field
    is exact, so within rounding), written and read back per vertex; a left hand the same."""
    net = layer.network
    tv, tf = net.template_vertices.double().numpy(), net.template_faces.numpy()
    lo, hi = tv.min(0), tv.max(0)
    colours = np.rint(_linear_colours(tv, lo, hi)).astype(np.uint8)
    source = tmp_path / "registered.ply"
    trimesh.Trimesh(tv, tf, vertex_colors=colours, process=False).export(source)
    c = layer.correspondence()
    at = (c.barycentric.double().numpy()[..., None] * tv[tf[c.face.numpy()]]).sum(1)
    want = _linear_colours(at, lo, hi)
    for left in (False, True):
        with torch.no_grad():
            kp = mirror_keypoints(layer.rest_keypoints) if left else layer.rest_keypoints
            out = layer(kp, is_left=left, sanity_checks=False)
        path = tmp_path / f"hand_{int(left)}{suffix}"
        assert layer.export(path, out.vertices, is_left=left, texture=source) == path
        back = trimesh.load(path, force="mesh", process=False)
        assert len(back.vertices) == layer.num_vertices
        got = np.asarray(back.visual.vertex_colors, dtype=np.float64)
        np.testing.assert_allclose(got[:, :3], want[:, :3], atol=1.6)  # rounding of both
        np.testing.assert_allclose(back.vertices, out.vertices.numpy(), atol=1e-6)
        assert back.volume > 0  # outward, the left hand too


def test_vertex_colours_of_another_topology_or_none_are_named(layer, tmp_path):
    with torch.no_grad():
        v = layer(layer.rest_keypoints, sanity_checks=False).vertices
    box = trimesh.creation.box()
    box.visual.vertex_colors = np.full((len(box.vertices), 4), 200, np.uint8)
    box.export(tmp_path / "box.ply")
    n = len(layer.network.template_vertices)
    with pytest.raises(ValueError, match=rf"box\.ply: 8 vertices, the template has {n}"):
        layer.export(tmp_path / "h.ply", v, texture=tmp_path / "box.ply")
    trimesh.creation.box().export(tmp_path / "plain.ply")
    with pytest.raises(ValueError, match=r"plain\.ply: no per-vertex colours"):
        layer.export(tmp_path / "h.ply", v, texture=tmp_path / "plain.ply")
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ValueError, match=r"broken\.ply: not a readable mesh"):
        layer.export(tmp_path / "h.ply", v, texture=tmp_path / "broken.ply")
    with pytest.raises(FileNotFoundError, match=r"texture mesh not found: .*gone\.glb"):
        layer.export(tmp_path / "h.ply", v, texture=tmp_path / "gone.glb")
    assert not (tmp_path / "h.ply").exists()
