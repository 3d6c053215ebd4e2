"""The template's UV layout, its transfer through the correspondence, textured files, and the
project's own textures (phrit.layer.texture)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from phrit.layer.texture import (
    checkerboard,
    load_texture,
    painted_skin,
    sample_texture,
    template_uv,
    textured_layout,
    webxr_uv_mesh,
    write_png,
    write_textured_mesh,
)
from phrit.world.template import load_webxr_hand


def test_template_uv_of_the_webxr_hand_is_its_texcoord():
    """The welded WebXR hand as the template: every face corner gets the glb's own
    TEXCOORD_0 (v flipped to the OBJ convention) and its own chart."""
    source = webxr_uv_mesh()
    hand = load_webxr_hand()
    assert len(np.unique(source.chart)) == 3
    assert source.uv.min() >= 0 and source.uv.max() <= 1
    got = template_uv(hand.vertices, hand.faces, source)
    np.testing.assert_allclose(got.uv, source.uv, atol=1e-9)
    np.testing.assert_array_equal(got.chart, source.chart)


def test_template_far_from_the_uv_source_is_refused():
    hand = load_webxr_hand()
    with pytest.raises(ValueError, match=r"vertex \d+ is 20\.0 mm from the UV source"):
        template_uv(hand.vertices + [0.02, 0.0, 0.0], hand.faces)


def test_layout_splits_seams_and_keeps_uvs_of_a_chart_continuous():
    """A subdivided WebXR hand as the output mesh (every vertex on the template): faces that
    straddle a seam take one chart, so no UV edge jumps across the atlas, while per-vertex
    UVs (no split) would."""
    source = webxr_uv_mesh()
    hand = load_webxr_hand()
    tuv = template_uv(hand.vertices, hand.faces, source)
    v, f = trimesh.remesh.subdivide(hand.vertices, hand.faces)
    from phrit.layer.model import template_location

    face, bary = template_location(v, hand.vertices, hand.faces)
    layout = textured_layout(face, bary, f, tuv)
    np.testing.assert_array_equal(layout.vertex[layout.faces], f)  # same faces, split vertices
    assert len(layout.vertex) > len(v)  # seam vertices are duplicated
    edge = lambda uv, ff: np.linalg.norm(uv[ff] - uv[np.roll(ff, 1, 1)], axis=-1).max()  # noqa: E731
    assert edge(layout.uv, layout.faces) < 0.1
    own = np.einsum("vk,vkc->vc", bary, tuv.uv[face])
    assert edge(own, f) > 0.3  # what the split avoids


def test_sample_texture_bilinear_known_values():
    img = np.array([[[0, 0, 0], [255, 0, 0]], [[0, 255, 0], [0, 0, 255]]], np.uint8)
    uv = np.array([[0.25, 0.75], [0.75, 0.75], [0.25, 0.25], [0.5, 0.5]])  # top row = v 0.75
    got = sample_texture(img, uv)
    np.testing.assert_allclose(got[:3], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(got[3], [0.25, 0.25, 0.25])


def test_load_texture_names_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="texture image not found: .*nope.png"):
        load_texture(tmp_path / "nope.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really")
    with pytest.raises(ValueError, match=r"texture .*bad\.png: not a readable image"):
        load_texture(bad)
    with pytest.raises(ValueError, match=r"texture: expected an \(H, W, 3\|4\) uint8"):
        load_texture(np.zeros((4, 4), np.uint8))


def _tetrahedron():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    uv = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9], [0.5, 0.5]])
    return v, f, uv


@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_textured_mesh_loads_back_with_uvs_and_image(tmp_path, suffix):
    v, f, uv = _tetrahedron()
    img = checkerboard(64, 4)
    written = write_textured_mesh(tmp_path / f"m{suffix}", v, f, uv, img)
    names = {p.name for p in written}
    assert names == ({"m.obj", "m.mtl", "m.png"} if suffix == ".obj" else {"m.glb"})
    back = trimesh.load(tmp_path / f"m{suffix}", force="mesh", process=False)
    assert isinstance(back.visual, trimesh.visual.TextureVisuals)
    mat = back.visual.material
    image = mat.image if suffix == ".obj" else mat.baseColorTexture
    np.testing.assert_array_equal(np.asarray(image.convert("RGB")), img)
    # the vertex order may change on reading: compare each vertex's uv by its position
    order = [int(np.argmin(np.linalg.norm(v - p, axis=1))) for p in back.vertices]
    np.testing.assert_allclose(back.visual.uv, uv[order], atol=1e-6)
    assert back.volume == pytest.approx(1 / 6)


def test_textured_mesh_refuses_other_suffixes(tmp_path):
    v, f, uv = _tetrahedron()
    with pytest.raises(ValueError, match=r"m\.ply: a textured mesh is written as \.obj or \.glb"):
        write_textured_mesh(tmp_path / "m.ply", v, f, uv, checkerboard(16, 4))


def test_checkerboard_cells():
    img = checkerboard(64, 4)
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    assert (img[0, 0] == 237).all()  # top-left cell light
    assert not (img[0, 16] == 237).all() and (img[16, 16] == 237).all()
    assert (img[0, 16] != img[0, 48]).any()  # dark cells differ along u


def test_painted_skin_covers_the_atlas_and_has_nails(tmp_path):
    img = painted_skin(128)
    assert img.shape == (128, 128, 3) and img.min(axis=2).max() > 0
    assert (img.reshape(-1, 3).sum(1) > 0).all()  # every texel painted (islands padded)
    nail_like = (img[..., 0] > 235) & (img[..., 2] > 180)  # near-white nail tips
    assert nail_like.any()
    write_png(tmp_path / "s.png", img)
    np.testing.assert_array_equal(load_texture(tmp_path / "s.png"), img)
