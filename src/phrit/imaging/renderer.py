"""Headless mesh renderer: mesh + per-vertex albedo + pinhole camera (K, R, t) + lights ->
RGB, depth, mask.

Shape letters: ``V`` vertices, ``F`` faces, ``H x W`` image, ``L`` lights.

Two backends behind one interface (:class:`Renderer`, chosen by :func:`make_renderer`):

* :class:`GLRenderer`: OpenGL 3.3 through ``moderngl`` on an EGL context, which Mesa's
  ``llvmpipe`` provides on a machine with no display and no GPU (a GPU's EGL driver works the
  same). Rasterised at ``supersample`` x the resolution and box-filtered down, so edges are
  anti-aliased and the mask is the pixel's coverage >= 1/2.
* :class:`RayRenderer`: ray casting with ``trimesh`` (Embree through ``embreex`` when
  installed, trimesh's pure-numpy intersector otherwise), one ray per pixel centre (or
  ``supersample``² rays). No GL needed; ~10x slower.

``make_renderer("auto")`` takes the GL backend and falls back to ray casting when EGL or
moderngl is missing, logging one warning per process.

Conventions (both backends, checked against each other in ``tests/imaging``):

* Camera: OpenCV's. ``x_cam = R x_world + t``; x right, y down, z forward (metres);
  pixel ``(u, v) = (fx x / z + cx, fy y / z + cy)``; the centre of pixel column ``j`` / row ``i``
  is at ``u = j`` / ``v = i``, so a keypoint projected with ``K`` indexes the image as
  ``image[round(v), round(u)]``. Row 0 of every output is the top of the image.
* Depth: camera-frame z of the visible surface, metres; 0 where the mask is off.
* Shading, in linear RGB: ``albedo * (ambient + sum_l c_l * wrap(n . l)) +
  specular * sum_l c_l * max(n . h, 0)^shininess`` with Blinn's half vector ``h``, the
  wrapped diffuse ``wrap(x) = max((x + w) / (1 + w), 0)`` (``w`` = :attr:`Lighting.wrap`, a
  cheap stand-in for skin's subsurface scattering) and directional lights given in the camera
  frame (``direction`` points from the surface towards the light). Albedo is given in sRGB
  (``[0, 1]``), decoded with gamma 2.2, and the result encoded back with 1 / 2.2 and clipped.
* Faces are rendered from both sides (no culling); the normals are the area-weighted vertex
  normals of the given winding, flipped per pixel towards the camera.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "Camera",
    "GLRenderer",
    "Light",
    "Lighting",
    "RayRenderer",
    "Renderer",
    "Rendering",
    "egl_available",
    "make_renderer",
    "vertex_normals",
]

GAMMA = 2.2
MAX_LIGHTS = 4


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: intrinsics ``K`` (3, 3) in pixels, world -> camera ``R`` (3, 3), ``t``
    (3,) metres, and the image size."""

    K: np.ndarray
    width: int
    height: int
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"Camera: K must be a finite (3, 3) matrix, got shape {K.shape}")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9:
            raise ValueError("Camera: K needs positive focal lengths and last row (0, 0, 1)")
        R, t = np.asarray(self.R, np.float64), np.asarray(self.t, np.float64).reshape(-1)
        if R.shape != (3, 3) or np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError("Camera: R must be a (3, 3) rotation")
        if t.shape != (3,):
            raise ValueError(f"Camera: t must have 3 values, got {t.shape}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"Camera: bad image size {self.width} x {self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) camera-frame points."""
        return np.asarray(points, np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates and (N,) depths of (N, 3) world points."""
        x = self.to_camera(points)
        z = x[:, 2]
        uv = x[:, :2] / z[:, None] * self.K[[0, 1], [0, 1]] + self.K[:2, 2]
        return uv, z

    def scaled(self, factor: int) -> Camera:
        """The same camera at ``factor`` x the resolution (pixel centres kept consistent)."""
        K = self.K.copy()
        K[:2, :2] *= factor
        K[:2, 2] = factor * (K[:2, 2] + 0.5) - 0.5
        return Camera(K, self.width * factor, self.height * factor, self.R, self.t)


@dataclass(frozen=True)
class Light:
    """A directional light: ``direction`` (3,) camera frame, towards the light; ``color`` (3,)
    linear RGB intensity."""

    direction: tuple[float, float, float]
    color: tuple[float, float, float]


@dataclass(frozen=True)
class Lighting:
    """Ambient (3,) linear RGB, up to :data:`MAX_LIGHTS` lights, Blinn-Phong specular."""

    ambient: tuple[float, float, float] = (0.3, 0.3, 0.3)
    lights: tuple[Light, ...] = (Light((0.0, -0.3, -1.0), (0.8, 0.8, 0.8)),)
    specular: float = 0.1
    shininess: float = 20.0
    wrap: float = 0.3

    def __post_init__(self) -> None:
        if len(self.lights) > MAX_LIGHTS:
            raise ValueError(f"Lighting: at most {MAX_LIGHTS} lights, got {len(self.lights)}")
        for light in self.lights:
            if np.linalg.norm(light.direction) < 1e-9:
                raise ValueError("Lighting: a light has a zero direction")
        if self.specular < 0 or self.shininess <= 0 or self.wrap < 0:
            raise ValueError("Lighting: specular >= 0, shininess > 0 and wrap >= 0 required")

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, 3) unit directions and (L, 3) colours."""
        d = np.array([lt.direction for lt in self.lights], np.float64).reshape(-1, 3)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        c = np.array([lt.color for lt in self.lights], np.float64).reshape(-1, 3)
        return d, c


@dataclass
class Rendering:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) float32 sRGB in [0, 1] of the surface (0 off it; not premultiplied).
        alpha: (H, W) float32 coverage in [0, 1] (for compositing: ``a rgb + (1 - a) bg``).
        depth: (H, W) float32 camera z in metres, 0 off the mask.
        mask: (H, W) bool, coverage >= 1/2.
    """

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


class Renderer(Protocol):
    name: str

    def render(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray,
        camera: Camera,
        lighting: Lighting,
        subject: np.ndarray | None = None,
    ) -> Rendering:
        """Render (V, 3) world vertices, (F, 3) faces, (V, 3) sRGB albedo. ``subject`` (V,)
        bool marks the vertices whose faces make the mask (default: all; e.g. the hand and
        not the forearm rendered with it)."""
        ...


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of (V, 3) vertices, (F, 3) faces."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = _incidence(faces, len(vertices)) @ fn
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)


_INCIDENCE: dict = {}


def _incidence(faces: np.ndarray, num_vertices: int):
    """The (V, F) vertex-face incidence matrix (sparse), cached per topology."""
    import hashlib

    from scipy.sparse import csr_matrix

    key = (num_vertices, faces.shape, hashlib.blake2b(np.ascontiguousarray(faces)).hexdigest())
    if key not in _INCIDENCE:
        if len(_INCIDENCE) > 8:
            _INCIDENCE.clear()
        rows = faces.ravel()
        cols = np.repeat(np.arange(len(faces)), 3)
        _INCIDENCE[key] = csr_matrix(
            (np.ones(len(rows)), (rows, cols)), shape=(num_vertices, len(faces))
        )
    return _INCIDENCE[key]


def _check_mesh(vertices, faces, colors) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    c = np.asarray(colors, np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
        raise ValueError(f"render: vertices must be finite (V, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer) or not len(f):
        raise ValueError(
            f"render: faces must be a non-empty integer (F, 3), got {f.shape} {f.dtype}"
        )
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"render: face index outside [0, {len(v)})")
    if c.shape != v.shape:
        raise ValueError(f"render: colors must be (V, 3) = {v.shape}, got {c.shape}")
    return v, f.astype(np.int64), np.clip(c, 0.0, 1.0)


def _check_subject(subject, n: int) -> np.ndarray | None:
    if subject is None:
        return None
    m = np.asarray(subject)
    if m.shape != (n,) or m.dtype != np.bool_:
        raise ValueError(f"render: subject must be a ({n},) bool array, got {m.shape} {m.dtype}")
    return m.astype(np.float64)


def shade(
    points: np.ndarray, normals: np.ndarray, albedo: np.ndarray, lighting: Lighting
) -> np.ndarray:
    """Linear-light shading of (N, 3) camera-frame points with (N, 3) normals and (N, 3) sRGB
    albedo -> (N, 3) sRGB in [0, 1] (the formula of the module docstring)."""
    view = -points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-12)
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    n = np.where((n * view).sum(1, keepdims=True) < 0, -n, n)
    a = albedo**GAMMA
    light = np.broadcast_to(np.asarray(lighting.ambient, np.float64), a.shape).copy()
    spec = np.zeros_like(a)
    w = lighting.wrap
    for d, c in zip(*lighting.arrays(), strict=True):
        ndl = n @ d
        light += np.maximum((ndl + w) / (1 + w), 0.0)[:, None] * c
        h = view + d
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        s = np.maximum((n * h).sum(1), 0.0) ** lighting.shininess * (ndl > 0)
        spec += s[:, None] * c
    out = a * light + lighting.specular * spec
    return np.clip(out, 0.0, 1.0) ** (1.0 / GAMMA)


def _downsample(x: np.ndarray, f: int) -> np.ndarray:
    if f == 1:
        return x
    h, w = x.shape[0] // f, x.shape[1] // f
    return x.reshape(h, f, w, f, *x.shape[2:]).mean(axis=(1, 3))


def _resolve(
    rgb_cov: np.ndarray, depth_cov: np.ndarray, cov: np.ndarray, subject_cov: np.ndarray, f: int
) -> Rendering:
    """Supersampled premultiplied rgb (h, w, 3), depth (h, w), coverage (h, w) and subject
    coverage (h, w) -> Rendering."""
    a = _downsample(cov, f)
    safe = np.maximum(a, 1e-6)
    rgb = _downsample(rgb_cov, f) / safe[..., None]
    depth = _downsample(depth_cov, f) / safe
    mask = _downsample(subject_cov, f) >= 0.5
    rgb = np.where(a[..., None] > 0, rgb, 0.0)
    depth = np.where(mask, depth, 0.0)
    return Rendering(rgb.astype(np.float32), a.astype(np.float32), depth.astype(np.float32), mask)


# --------------------------------------------------------------------------------------------
# OpenGL (moderngl over EGL)
# --------------------------------------------------------------------------------------------
_VERTEX_SHADER = """
#version 330
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in float in_label;
uniform vec4 intr;   // fx fy cx cy
uniform vec2 size;   // W H
uniform vec2 clip;   // near far
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
out float v_label;
void main() {
    float z = in_pos.z;
    float u = intr.x * in_pos.x + intr.z * z;   // u * z
    float v = intr.y * in_pos.y + intr.w * z;   // v * z
    float n = clip.x, f = clip.y;
    // ndc = 2 (pixel + 0.5) / size - 1: pixel centres at integers, row 0 read back first
    gl_Position = vec4(2.0 * (u + 0.5 * z) / size.x - z, 2.0 * (v + 0.5 * z) / size.y - z,
                       (z * (f + n) - 2.0 * f * n) / (f - n), z);
    v_pos = in_pos;
    v_normal = in_normal;
    v_color = in_color;
    v_label = in_label;
}
"""

_FRAGMENT_SHADER = """
#version 330
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
in float v_label;
uniform vec3 ambient;
uniform int num_lights;
uniform vec3 light_dir[4];
uniform vec3 light_color[4];
uniform float specular;
uniform float shininess;
uniform float wrap;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec2 out_depth;
uniform vec2 clip;
void main() {
    // guard against rasteriser artefacts of triangles that cross the camera plane
    if (v_pos.z < clip.x) discard;
    vec3 view = normalize(-v_pos);
    vec3 n = normalize(v_normal);
    if (dot(n, view) < 0.0) n = -n;
    vec3 a = pow(clamp(v_color, 0.0, 1.0), vec3(2.2));
    vec3 light = ambient;
    vec3 spec = vec3(0.0);
    for (int i = 0; i < num_lights; ++i) {
        float ndl = dot(n, light_dir[i]);
        light += max((ndl + wrap) / (1.0 + wrap), 0.0) * light_color[i];
        vec3 h = normalize(view + light_dir[i]);
        float s = ndl > 0.0 ? pow(max(dot(n, h), 0.0), shininess) : 0.0;
        spec += s * light_color[i];
    }
    vec3 c = a * light + specular * spec;
    out_color = vec4(pow(clamp(c, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
    out_depth = vec2(v_pos.z, v_label > 0.5 ? 1.0 : 0.0);
}
"""

_GL_STATE: dict = {}  # one EGL context and program per process


def _gl_context():
    if "ctx" not in _GL_STATE:
        import moderngl

        ctx = moderngl.create_context(standalone=True, backend="egl")
        prog = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        _GL_STATE.update(ctx=ctx, prog=prog, fbos={})
    return _GL_STATE


def egl_available() -> bool:
    """Whether a moderngl EGL context can be created here (tried once per process)."""
    if "available" not in _GL_STATE:
        try:
            _gl_context()
            _GL_STATE["available"] = True
        except Exception as err:  # ImportError, or moderngl's "cannot create EGL context"
            _GL_STATE["available"] = False
            _GL_STATE["error"] = f"{type(err).__name__}: {err}"
    return _GL_STATE["available"]


class GLRenderer:
    """Rasteriser on a headless EGL context (module docstring); ``supersample`` >= 1."""

    name = "gl"

    def __init__(self, samples: int = 4, near: float = 0.01, far: float = 10.0):
        if not egl_available():
            raise RuntimeError(f"GLRenderer: no EGL context ({_GL_STATE.get('error')})")
        if int(samples) not in (1, 2, 4, 8):
            raise ValueError(f"GLRenderer: samples must be 1, 2, 4 or 8, got {samples}")
        self.samples = int(samples)
        self.near, self.far = float(near), float(far)

    def _fbos(self, w: int, h: int):
        """(multisampled, resolved) framebuffers of size w x h, cached per size."""
        st = _GL_STATE
        key = (w, h, self.samples)
        if key not in st["fbos"]:
            ctx = st["ctx"]
            ms_samples = self.samples if self.samples > 1 else 0
            ms = ctx.framebuffer(
                color_attachments=[
                    ctx.renderbuffer((w, h), 4, samples=ms_samples, dtype="f4"),
                    ctx.renderbuffer((w, h), 2, samples=ms_samples, dtype="f4"),
                ],
                depth_attachment=ctx.depth_renderbuffer((w, h), samples=ms_samples),
            )
            resolved = ctx.framebuffer(
                color_attachments=[
                    ctx.renderbuffer((w, h), 4, dtype="f4"),
                    ctx.renderbuffer((w, h), 2, dtype="f4"),
                ]
            )
            st["fbos"][key] = (ms, resolved)
        return st["fbos"][key]

    def render(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray,
        camera: Camera,
        lighting: Lighting,
        subject: np.ndarray | None = None,
    ) -> Rendering:
        import moderngl

        v, f, c = _check_mesh(vertices, faces, colors)
        subject = _check_subject(subject, len(v))
        cam = camera
        pc = cam.to_camera(v)
        nc = vertex_normals(v, f) @ cam.R.T
        st = _GL_STATE
        ctx, prog = st["ctx"], st["prog"]
        label = np.ones((len(v), 1)) if subject is None else subject[:, None]
        vbo = ctx.buffer(np.concatenate([pc, nc, c, label], 1).astype("f4").tobytes())
        ibo = ctx.buffer(f.astype("i4").tobytes())
        vao = ctx.vertex_array(
            prog,
            [(vbo, "3f 3f 3f 1f", "in_pos", "in_normal", "in_color", "in_label")],
            index_buffer=ibo,
        )
        K = cam.K
        prog["intr"].value = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        prog["size"].value = (cam.width, cam.height)
        prog["clip"].value = (self.near, self.far)
        prog["ambient"].value = tuple(float(x) for x in lighting.ambient)
        d, col = lighting.arrays()
        dirs = np.zeros((MAX_LIGHTS, 3), "f4")
        cols = np.zeros((MAX_LIGHTS, 3), "f4")
        dirs[: len(d)], cols[: len(d)] = d, col
        prog["num_lights"].value = len(d)
        prog["light_dir"].write(dirs.tobytes())
        prog["light_color"].write(cols.tobytes())
        prog["specular"].value = float(lighting.specular)
        prog["shininess"].value = float(lighting.shininess)
        prog["wrap"].value = float(lighting.wrap)
        w, h = cam.width, cam.height
        ms, resolved = self._fbos(w, h)
        ms.use()
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        ms.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        vao.render(moderngl.TRIANGLES)
        # resolving averages the samples: coverage-weighted colour, depth and label
        if self.samples > 1:
            ctx.copy_framebuffer(resolved, ms)  # blits every colour attachment
            src = resolved
        else:
            src = ms
        rgba = np.frombuffer(src.read(components=4, attachment=0, dtype="f4"), "f4")
        zl = np.frombuffer(src.read(components=2, attachment=1, dtype="f4"), "f4")
        vao.release()
        vbo.release()
        ibo.release()
        rgba = rgba.reshape(h, w, 4)
        zl = zl.reshape(h, w, 2)
        return _resolve(rgba[..., :3], zl[..., 0], rgba[..., 3], zl[..., 1], 1)


# --------------------------------------------------------------------------------------------
# Ray casting (trimesh, Embree when available)
# --------------------------------------------------------------------------------------------
class RayRenderer:
    """Ray caster (module docstring); ``supersample`` >= 1 rays per pixel side."""

    name = "ray"

    def __init__(self, supersample: int = 1):
        if int(supersample) < 1:
            raise ValueError(f"RayRenderer: supersample must be >= 1, got {supersample}")
        self.supersample = int(supersample)

    def render(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray,
        camera: Camera,
        lighting: Lighting,
        subject: np.ndarray | None = None,
    ) -> Rendering:
        import trimesh

        v, f, c = _check_mesh(vertices, faces, colors)
        subject = _check_subject(subject, len(v))
        cam = camera.scaled(self.supersample)
        pc = cam.to_camera(v)
        nc = vertex_normals(v, f) @ cam.R.T
        mesh = trimesh.Trimesh(pc, f, process=False)
        w, h = cam.width, cam.height
        jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        K = cam.K
        dirs = np.stack(
            [(jj - K[0, 2]) / K[0, 0], (ii - K[1, 2]) / K[1, 1], np.ones_like(jj)], -1
        ).reshape(-1, 3)
        # only the rays inside the projected bounding box can hit
        uv = pc[:, :2] / pc[:, 2:3] * K[[0, 1], [0, 1]] + K[:2, 2]
        lo, hi = np.floor(uv.min(0)) - 1, np.ceil(uv.max(0)) + 1
        pix = np.stack([jj.ravel(), ii.ravel()], 1)
        cand = np.flatnonzero(((pix >= lo) & (pix <= hi)).all(1))
        rgb = np.zeros((h * w, 3))
        depth = np.zeros(h * w)
        cov = np.zeros(h * w)
        sub = np.zeros(h * w)
        if cand.size and (pc[:, 2] > 0).all():
            d = dirs[cand] / np.linalg.norm(dirs[cand], axis=1, keepdims=True)
            loc, ray, tri = mesh.ray.intersects_location(np.zeros_like(d), d, multiple_hits=False)
            if len(ray):
                bary = trimesh.triangles.points_to_barycentric(pc[f[tri]], loc)
                n = np.einsum("pk,pkc->pc", bary, nc[f[tri]])
                alb = np.einsum("pk,pkc->pc", bary, c[f[tri]])
                px = cand[ray]
                rgb[px] = shade(loc, n, np.clip(alb, 0, 1), lighting)
                depth[px] = loc[:, 2]
                cov[px] = 1.0
                sub[px] = 1.0 if subject is None else subject[f[tri]].min(1)
        return _resolve(
            rgb.reshape(h, w, 3),
            depth.reshape(h, w),
            cov.reshape(h, w),
            sub.reshape(h, w),
            self.supersample,
        )


_FALLBACK_WARNED: list[bool] = []


def make_renderer(backend: str = "auto", samples: int | None = None) -> Renderer:
    """A renderer: ``"gl"`` (EGL, error if missing), ``"ray"`` or ``"auto"`` (GL, else ray
    casting with one logged warning per process). ``samples`` per pixel: GL's multisampling
    (default 4), the ray caster's rays per pixel side (default 1)."""
    if backend not in ("auto", "gl", "ray"):
        raise ValueError(f"renderer backend: expected 'auto', 'gl' or 'ray', got {backend!r}")
    if backend == "gl" or (backend == "auto" and egl_available()):
        return GLRenderer(samples=4 if samples is None else samples)
    if backend == "auto" and not _FALLBACK_WARNED:
        _FALLBACK_WARNED.append(True)
        log.warning(
            "no EGL context for moderngl (%s); rendering by ray casting (trimesh%s), ~10x slower",
            _GL_STATE.get("error"),
            " + embreex" if _has_embree() else ", no embreex: slow pure-numpy intersector",
        )
    return RayRenderer(supersample=1 if samples is None else samples)


def _has_embree() -> bool:
    try:
        import embreex  # noqa: F401
    except ImportError:
        return False
    return True
