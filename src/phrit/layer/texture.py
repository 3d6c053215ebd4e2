"""Textures on the hand layer's output: the template's UV layout, its transfer to any output
mesh through the dense correspondence, textured export (OBJ + MTL + PNG, glTF binary) and the
project's own textures (a UV checkerboard and a painted skin).

UV layout. The texture space is the WebXR hand's ``TEXCOORD_0`` (``data/webxr-generic-hand/
right.glb``, :mod:`phrit.world.template`), in trimesh's / OBJ's convention: ``(0, 0)`` is the
image's bottom-left corner (glTF's ``v`` is flipped on reading). Its glTF mesh is cut along UV
seams into :data:`charts <UVMesh.chart>` (connected components of the unwelded mesh: 3 for the
WebXR hand). The MANO-format template the network carries (``template_vertices`` /
``template_faces``) has no UVs of its own; :func:`template_uv` gives it per-face-corner UVs by
closest point on the WebXR surface (the world's model template is a decimation of that hand,
its vertices within 3 mm of it): each template face takes the chart of the WebXR face closest to
its centroid, and each of its corners the UV of its closest point *in that chart* (barycentric
coordinates not clipped, so a corner just across a seam extends the chart linearly). A template
far from the WebXR hand (another model's, e.g. the real MANO) is refused, naming the distance.

Transfer (:func:`textured_layout`). An output vertex's template location (face ``t`` and
barycentric ``b``: :meth:`phrit.layer.model.HandModel.correspondence`) gives its UV,
``Σ_k b_k uv[t, k]``. An output face takes the chart of the template face closest to its
centroid's template point; a corner whose own template face lies in another chart is
re-projected into the face's chart. A vertex used in several charts is split (one copy per
chart), so no triangle interpolates across a seam: the layout's ``vertex`` maps the split
vertices back to the output's. The layout is the same for every hand (pose, γ, side); a left
hand uses the same UVs with its faces reversed.

Per-vertex colours (:class:`VertexColours`). A texture can also come as the colours of a hand
mesh registered to the template -- the template's own topology, one colour per template vertex
(a coloured MANO-format registration, say): read from ``.ply`` / ``.obj`` / ``.off`` / ``.glb``
/ ``.gltf`` (vertex colours, or a UV texture sampled at the vertices), each output vertex takes
the barycentric blend of its template face's corner colours (:meth:`VertexColours.on`), and the
mesh is written with per-vertex colours (:func:`write_coloured_mesh`: ``.ply``, ``.obj`` with
``v x y z r g b``, ``.glb`` with ``COLOR_0``). :func:`load_texture_source` tells the two kinds
apart by the file's suffix.

Shapes: ``V`` output vertices, ``V'`` split vertices, ``F`` output faces, ``G`` template faces,
``T`` template vertices.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phrit.geometry.closest import closest_points_on_mesh
from phrit.layer.mesh import barycentric_coordinates

#: the largest distance (metres) of a template vertex from the WebXR hand for :func:`template_uv`
TEMPLATE_UV_MAX_DISTANCE_M = 0.005


@dataclass(frozen=True)
class UVMesh:
    """A mesh with per-face-corner UVs: ``vertices (N, 3)`` metres, ``faces (G, 3)``,
    ``uv (G, 3, 2)`` (OBJ convention) and ``chart (G,)`` int64, the UV island of each face."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    chart: np.ndarray


@dataclass(frozen=True)
class TexturedLayout:
    """An output mesh split along UV seams: split vertex ``i`` is output vertex ``vertex[i]``
    (``vertex (V',)`` int64) with UV ``uv[i]`` (``(V', 2)``); ``faces (F, 3)`` index the split
    vertices (right-hand winding, the output's faces one for one)."""

    vertex: np.ndarray
    uv: np.ndarray
    faces: np.ndarray

    def mesh(self, vertices: np.ndarray, is_left: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The split ``(V', 3)`` vertices of output ``vertices (V, 3)`` and ``(F, 3)`` faces,
        reversed for a left hand (whose vertices the layer has already mirrored)."""
        faces = self.faces[:, ::-1] if is_left else self.faces
        return np.asarray(vertices)[self.vertex], np.ascontiguousarray(faces)


def webxr_uv_mesh(path: str | Path | None = None) -> UVMesh:
    """The WebXR hand's glTF mesh as it is stored (unwelded at UV seams): its ``TEXCOORD_0`` per
    face corner and its charts."""
    import pygltflib
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from phrit.world.template import RIGHT_GLB, _read_accessor

    path = Path(RIGHT_GLB if path is None else path)
    if not path.is_file():
        raise FileNotFoundError(f"WebXR hand asset not found: {path}")
    gltf = pygltflib.GLTF2().load(str(path))
    prim = gltf.meshes[0].primitives[0]
    if prim.attributes.TEXCOORD_0 is None:
        raise ValueError(f"{path}: the mesh has no TEXCOORD_0")
    pos = _read_accessor(gltf, prim.attributes.POSITION).astype(np.float64)
    uv = _read_accessor(gltf, prim.attributes.TEXCOORD_0).astype(np.float64)
    faces = _read_accessor(gltf, prim.indices).reshape(-1, 3).astype(np.int64)
    uv[:, 1] = 1.0 - uv[:, 1]  # glTF's v runs down the image, OBJ's up
    n = len(pos)
    edges = sp.coo_matrix(
        (np.ones(faces.size), (faces.ravel(), np.roll(faces, 1, axis=1).ravel())), shape=(n, n)
    )
    _, label = connected_components(edges, directed=False)
    return UVMesh(pos, faces, uv[faces], label[faces[:, 0]].astype(np.int64))


def uv_in_chart(points: np.ndarray, chart: np.ndarray, source: UVMesh) -> np.ndarray:
    """``(N, 2)`` UVs of ``points (N, 3)``, each at its closest point on ``source``'s faces of
    its ``chart (N,)`` (barycentric coordinates of the projection, not clipped)."""
    points = np.asarray(points, dtype=np.float64)
    out = np.zeros((len(points), 2))
    for c in np.unique(chart):
        sel = np.flatnonzero(chart == c)
        in_chart = np.flatnonzero(source.chart == c)
        _, _, near = closest_points_on_mesh(points[sel], source.vertices, source.faces[in_chart])
        face = in_chart[near]
        bary = barycentric_coordinates(points[sel], source.vertices[source.faces[face]])
        out[sel] = np.einsum("nk,nkc->nc", bary, source.uv[face])
    return out


def template_uv(
    vertices: np.ndarray,
    faces: np.ndarray,
    source: UVMesh | None = None,
    max_distance: float = TEMPLATE_UV_MAX_DISTANCE_M,
) -> UVMesh:
    """The template ``vertices (T, 3)`` / ``faces (G, 3)`` with per-face-corner UVs from
    ``source`` (default: :func:`webxr_uv_mesh`), as the module docstring says. A ValueError
    when a template vertex is farther than ``max_distance`` metres from ``source``."""
    source = webxr_uv_mesh() if source is None else source
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    dist, _, _ = closest_points_on_mesh(v, source.vertices, source.faces)
    if dist.max() > max_distance:
        raise ValueError(
            f"template: vertex {int(dist.argmax())} is {dist.max() * 1e3:.1f} mm from the UV "
            f"source hand (at most {max_distance * 1e3:.1f} mm): this template has no UV layout"
        )
    _, _, near = closest_points_on_mesh(v[f].mean(1), source.vertices, source.faces)
    chart = source.chart[near]
    uv = uv_in_chart(v[f].reshape(-1, 3), np.repeat(chart, 3), source).reshape(-1, 3, 2)
    return UVMesh(v, f, uv, chart)


def textured_layout(
    face: np.ndarray, barycentric: np.ndarray, faces: np.ndarray, template: UVMesh
) -> TexturedLayout:
    """The :class:`TexturedLayout` of an output mesh with ``faces (F, 3)`` whose vertices sit
    at template ``face (V,)`` / ``barycentric (V, 3)`` on ``template`` (:func:`template_uv`)."""
    face = np.asarray(face, dtype=np.int64)
    bary = np.asarray(barycentric, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    corners = template.vertices[template.faces[face]]  # (V, 3, 3)
    point = np.einsum("vk,vkc->vc", bary, corners)  # each vertex's template point
    own_chart = template.chart[face]
    own_uv = np.einsum("vk,vkc->vc", bary, template.uv[face])
    _, _, near = closest_points_on_mesh(point[faces].mean(1), template.vertices, template.faces)
    face_chart = np.repeat(template.chart[near], 3)  # (3F,) the chart of each corner's face
    corner_vertex = faces.ravel()
    corner_uv = own_uv[corner_vertex]
    moved = own_chart[corner_vertex] != face_chart
    if moved.any():
        pts = point[corner_vertex[moved]]
        corner_uv[moved] = uv_in_chart(pts, face_chart[moved], template)
    key = corner_vertex * (int(template.chart.max()) + 1) + face_chart
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return TexturedLayout(
        vertex=corner_vertex[first],
        uv=corner_uv[first],
        faces=inverse.reshape(-1, 3).astype(np.int64),
    )


# --- images ---------------------------------------------------------------------------------
def load_texture(texture) -> np.ndarray:
    """A texture image ``(H, W, 3)`` uint8 RGB from a path (any format Pillow reads) or an
    ``(H, W, 3 | 4)`` uint8 array (alpha dropped). Missing or unreadable files are named."""
    if isinstance(texture, np.ndarray):
        img = texture
        if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8 or not img.size:
            raise ValueError(
                f"texture: expected an (H, W, 3|4) uint8 image, got {img.shape} {img.dtype}"
            )
        return np.ascontiguousarray(img[..., :3])
    from PIL import Image, UnidentifiedImageError

    path = Path(texture)
    if not path.is_file():
        raise FileNotFoundError(f"texture image not found: {path}")
    try:
        with Image.open(path) as im:
            img = np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ValueError(f"texture {path}: not a readable image ({exc})") from exc
    if not img.size:
        raise ValueError(f"texture {path}: empty image")
    return np.ascontiguousarray(img)


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(N, 3)`` in [0, 1] of ``image (H, W, 3)`` uint8 at ``uv (N, 2)``
    (OBJ convention; clamped to the image)."""
    img = np.asarray(image, dtype=np.float64) / 255.0
    h, w = img.shape[:2]
    x = np.clip(np.asarray(uv[:, 0]) * w - 0.5, 0, w - 1)
    y = np.clip((1.0 - np.asarray(uv[:, 1])) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _png_bytes(image: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write ``image (H, W, 3)`` uint8 as a PNG, atomically."""
    from phrit.util.atomic import write_bytes

    return write_bytes(path, _png_bytes(np.asarray(image, dtype=np.uint8)))


def write_textured_mesh(
    path: str | Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, image
) -> list[Path]:
    """Write a textured mesh (``vertices (N, 3)``, ``faces (F, 3)``, ``uv (N, 2)`` per vertex,
    ``image`` as :func:`load_texture` takes it) and return the files written:

    * ``.obj``: the OBJ, ``<stem>.mtl`` (material ``skin``, ``map_Kd``) and ``<stem>.png``
      beside it;
    * ``.glb``: one glTF binary with ``TEXCOORD_0`` and the image as a PBR base colour.

    Each file is written atomically."""
    from phrit.util.atomic import write_bytes, write_text

    path = Path(path)
    img = load_texture(image)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    t = np.asarray(uv, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or t.shape != (len(v), 2):
        raise ValueError(f"vertices {v.shape} and uv {t.shape}: expected (N, 3) and (N, 2)")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        mtl, png = path.with_suffix(".mtl"), path.with_suffix(".png")
        lines = [f"mtllib {mtl.name}", "usemtl skin"]
        lines += [f"v {a:.9g} {b:.9g} {c:.9g}" for a, b, c in v]
        lines += [f"vt {a:.9g} {b:.9g}" for a, b in t]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f + 1]
        write_bytes(png, _png_bytes(img))
        write_text(mtl, f"newmtl skin\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {png.name}\n")
        write_text(path, "\n".join(lines) + "\n")
        return [path, mtl, png]
    if suffix == ".glb":
        import trimesh
        from PIL import Image

        material = trimesh.visual.material.PBRMaterial(
            baseColorTexture=Image.fromarray(img), metallicFactor=0.0, roughnessFactor=0.7
        )
        visual = trimesh.visual.TextureVisuals(uv=t, material=material)
        mesh = trimesh.Trimesh(v, f, visual=visual, process=False)
        write_bytes(path, mesh.export(file_type="glb"))
        return [path]
    raise ValueError(f"{path}: a textured mesh is written as .obj or .glb, not {path.suffix!r}")


# --- per-vertex colours ---------------------------------------------------------------------
#: file suffixes read as a coloured hand mesh (per-vertex colours) rather than an image
MESH_TEXTURE_SUFFIXES = (".ply", ".obj", ".off", ".glb", ".gltf")


@dataclass(frozen=True)
class VertexColours:
    """RGBA ``colours (T, 4)`` uint8 of a hand mesh in the template's topology (``T`` its
    vertices); ``source``: where they came from (for messages)."""

    colours: np.ndarray
    source: str = "vertex colours"

    def on(self, template_faces: np.ndarray, face: np.ndarray, barycentric: np.ndarray):
        """The colours ``(V, 4)`` uint8 of points at template locations (``face (V,)`` into
        ``template_faces (G, 3)``, ``barycentric (V, 3)``): the blend of the face's corners'.
        A colour count other than the template's vertex count is a ValueError naming both."""
        tf = np.asarray(template_faces, dtype=np.int64)
        num = int(tf.max()) + 1 if tf.size else 0
        if len(self.colours) != num:
            raise ValueError(
                f"{self.source}: {len(self.colours)} vertices, the template has {num}: per-vertex "
                "colours must come from a mesh registered to the template (its topology)"
            )
        corners = self.colours[tf[np.asarray(face)]].astype(np.float64)  # (V, 3, 4)
        blend = (np.asarray(barycentric, dtype=np.float64)[..., None] * corners).sum(1)
        return np.clip(np.rint(blend), 0, 255).astype(np.uint8)


def load_vertex_colours(source) -> VertexColours:
    """:class:`VertexColours` from a ``(T, 3 | 4)`` uint8 array, or a mesh file (any suffix of
    :data:`MESH_TEXTURE_SUFFIXES`) with per-vertex colours or a UV texture (sampled at its
    vertices). Missing files, unreadable meshes and meshes without colours are named."""
    if isinstance(source, VertexColours):
        return source
    if isinstance(source, np.ndarray):
        c = source
        if c.ndim != 2 or c.shape[1] not in (3, 4) or c.dtype != np.uint8 or not len(c):
            raise ValueError(
                f"vertex colours: expected a (T, 3|4) uint8 array, got {c.shape} {c.dtype}"
            )
        if c.shape[1] == 3:
            c = np.concatenate([c, np.full((len(c), 1), 255, np.uint8)], axis=1)
        return VertexColours(np.ascontiguousarray(c))
    import trimesh

    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"texture mesh not found: {path}")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise ValueError(
            f"texture {path}: not a readable mesh ({type(exc).__name__}: {exc})"
        ) from exc
    kind = getattr(mesh.visual, "kind", None)
    if kind == "texture":
        try:
            mesh.visual = mesh.visual.to_color()
        except Exception as exc:
            raise ValueError(f"texture {path}: its UV texture cannot be sampled ({exc})") from exc
        kind = mesh.visual.kind
    if kind != "vertex":
        raise ValueError(
            f"texture {path}: no per-vertex colours (a coloured mesh registered to the template, "
            "or an image in its UV layout)"
        )
    colours = np.asarray(mesh.visual.vertex_colors, dtype=np.uint8)
    return VertexColours(np.ascontiguousarray(colours[:, :4]), source=str(path))


def load_texture_source(texture):
    """An image ``(H, W, 3)`` uint8 (:func:`load_texture`) or :class:`VertexColours`
    (:func:`load_vertex_colours`): a path with a suffix of :data:`MESH_TEXTURE_SUFFIXES`, a
    :class:`VertexColours` or a ``(T, 3|4)`` array are vertex colours, anything else an image."""
    if isinstance(texture, VertexColours):
        return texture
    if isinstance(texture, np.ndarray) and texture.ndim == 2:
        return load_vertex_colours(texture)
    if isinstance(texture, (str, Path)) and Path(texture).suffix.lower() in MESH_TEXTURE_SUFFIXES:
        return load_vertex_colours(texture)
    return load_texture(texture)


#: formats :func:`write_coloured_mesh` writes
COLOURED_MESH_SUFFIXES = (".ply", ".obj", ".glb")


def write_coloured_mesh(
    path: str | Path, vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray
) -> Path:
    """Write ``vertices (N, 3)``, ``faces (F, 3)`` with RGBA ``colours (N, 4)`` uint8 per vertex,
    atomically: ``.ply`` (binary, ``red green blue alpha``), ``.obj`` (``v x y z r g b``, the
    colour in [0, 1]) or ``.glb`` (``COLOR_0``)."""
    from phrit.util.atomic import write_bytes, write_text

    path = Path(path)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c = np.asarray(colours, dtype=np.uint8)
    if v.ndim != 2 or v.shape[1] != 3 or c.shape != (len(v), 4):
        raise ValueError(f"vertices {v.shape} and colours {c.shape}: expected (N, 3) and (N, 4)")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        rgb = c[:, :3] / 255.0
        lines = [
            f"v {a:.9g} {b:.9g} {z:.9g} {r:.6g} {g:.6g} {bl:.6g}"
            for (a, b, z), (r, g, bl) in zip(v, rgb, strict=True)
        ]
        lines += [f"f {a} {b} {z}" for a, b, z in f + 1]
        return write_text(path, "\n".join(lines) + "\n")
    if suffix in (".ply", ".glb"):
        import trimesh

        mesh = trimesh.Trimesh(v, f, vertex_colors=c, process=False)
        return write_bytes(path, mesh.export(file_type=suffix[1:]))
    raise ValueError(
        f"{path}: a mesh with vertex colours is written as {', '.join(COLOURED_MESH_SUFFIXES)}, "
        f"not {path.suffix!r}"
    )


# --- the project's own textures ---------------------------------------------------------------
def checkerboard(size: int = 512, squares: int = 16) -> np.ndarray:
    """A UV checkerboard ``(size, size, 3)`` uint8: ``squares`` x ``squares`` cells, light
    cells grey-white, dark cells coloured by their place (hue along ``u``, brightness along
    ``v``) so that orientation and continuity across seams can be read off a render."""
    import matplotlib.colors as mcolors

    if size < squares or squares < 2:
        raise ValueError(f"checkerboard: need size >= squares >= 2, got {size}, {squares}")
    c = (np.arange(size) * squares) // size
    col, row = np.meshgrid(c, c)  # row 0 is the image's top: v = 1
    hsv = np.stack(
        [col / squares, np.full(col.shape, 0.75), 0.45 + 0.45 * (squares - 1 - row) / squares], -1
    )
    dark = mcolors.hsv_to_rgb(hsv)
    light = np.full_like(dark, 0.93)
    img = np.where(((row + col) % 2 == 0)[..., None], light, dark)
    return np.round(img * 255).astype(np.uint8)


def _rasterise_uv(source: UVMesh, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Which face ``(size, size)`` (-1: none) covers each texel centre, and its barycentric
    coordinates ``(size, size, 3)`` there; row 0 is the image's top."""
    face = np.full((size, size), -1, np.int64)
    bary = np.zeros((size, size, 3))
    px = source.uv * size  # pixel coordinates: x = u W, y = (1 - v) H
    px[..., 1] = size - px[..., 1]
    for i, tri in enumerate(px):
        lo = np.clip(np.floor(tri.min(0) - 0.5).astype(int), 0, size - 1)
        hi = np.clip(np.ceil(tri.max(0) + 0.5).astype(int), 0, size - 1)
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        p = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], 1)
        a, b, c = tri
        m = np.array([b - a, c - a]).T
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        w12 = np.linalg.solve(m, (p - a).T).T
        w = np.column_stack([1 - w12.sum(1), w12])
        inside = (w >= -1e-9).all(1)
        face[ys.ravel()[inside], xs.ravel()[inside]] = i
        bary[ys.ravel()[inside], xs.ravel()[inside]] = w[inside]
    return face, bary


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def painted_skin(size: int = 512) -> np.ndarray:
    """A painted hand texture ``(size, size, 3)`` uint8 in the WebXR hand's UV layout, from
    the template's geometry alone: skin darker on the back of the hand than on the palm,
    fingernails on the back of each distal part (a lighter free edge at the tip), and creases
    across the palm side of the finger joints (faint on the back). Texels outside the UV
    islands take the colour of the nearest island texel, so UVs just across a seam read skin.
    """
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    from phrit.conventions import MANO_JOINT_TO_KEYPOINT
    from phrit.world.template import load_webxr_hand

    hand = load_webxr_hand()
    source = webxr_uv_mesh()
    welded = cKDTree(hand.vertices).query(source.vertices)[1]
    face, bary = _rasterise_uv(source, size)
    on = face >= 0
    f, b = face[on], bary[on]
    tri = source.vertices[source.faces[f]]
    x = np.einsum("nk,nkc->nc", b, tri)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    weights = np.einsum("nk,nkp->np", b, hand.weights[welded[source.faces[f]]])
    part = weights.argmax(1)
    rot, pivot = hand.part_rotations[part], hand.part_pivots[part]
    local = np.einsum("nji,nj->ni", rot, x - pivot)  # part frame: bone along -z, +y dorsal
    n_local = np.einsum("nji,nj->ni", rot, normal)
    # the back of the hand: the part frame's +y, the wrist's for the thumb's metacarpal (part
    # 13, inside the palm, whose frame is turned with the thumb)
    back_axis = np.where((part == 13)[:, None], hand.part_rotations[0][:, 1], rot[:, :, 1])
    dorsal = _smoothstep((normal * back_axis).sum(1), -0.35, 0.35)
    palm_rgb, back_rgb = np.array([0.93, 0.72, 0.63]), np.array([0.82, 0.60, 0.48])
    rgb = palm_rgb + dorsal[:, None] * (back_rgb - palm_rgb)

    # parts 3, 6, 9, 12, 15 are the distal phalanges; the tip keypoint ends each
    tip_of = {3: 8, 6: 12, 9: 20, 12: 16, 15: 4}
    for p, tip in tip_of.items():
        sel = part == p
        length = np.linalg.norm(hand.keypoints[tip] - hand.part_pivots[p])
        along = -local[sel, 2] / length
        nail = (
            _smoothstep(n_local[sel, 1], 0.45, 0.65)
            * _smoothstep(along, 0.35, 0.45)
            * (1 - _smoothstep(np.abs(local[sel, 0]), 0.0045, 0.0060))
        )
        nail_rgb = np.where((along > 0.92)[:, None], [0.97, 0.93, 0.90], [0.95, 0.76, 0.74])
        rgb[sel] += nail[:, None] * (nail_rgb - rgb[sel])

    # creases: across each finger joint (the pivots of parts 2, 3, 5, 6, ..., and the thumb's)
    parent = {2: 1, 3: 2, 5: 4, 6: 5, 8: 7, 9: 8, 11: 10, 12: 11, 14: 13, 15: 14, 1: 0, 4: 0}
    parent.update({7: 0, 10: 0})
    for p, q in parent.items():
        joint = hand.keypoints[MANO_JOINT_TO_KEYPOINT[p]]
        axis = hand.part_rotations[p] @ np.array([0.0, 0.0, -1.0])
        sel = np.isin(part, [p, q]) & (np.linalg.norm(x - joint, axis=1) < 0.02)
        s = np.abs((x[sel] - joint) @ axis)
        strength = np.where(dorsal[sel] > 0.5, 0.25, 0.8)
        line = (1 - _smoothstep(s, 0.0006, 0.0018)) * strength
        rgb[sel] *= (1 - 0.35 * line)[:, None]

    img = np.zeros((size, size, 3))
    img[on] = rgb
    _, (iy, ix) = distance_transform_edt(~on, return_indices=True)
    img = img[iy, ix]
    return np.round(np.clip(img, 0, 1) * 255).astype(np.uint8)
