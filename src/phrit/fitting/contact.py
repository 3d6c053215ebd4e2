"""Hand–object contact: penetration of an object into a hand and pushing the hand out of it.

The penetration term uses a signed distance of the hand in posed space at points sampled on
the object's surface: a point ``p`` of the object lies ``depth(p) = max(0, -sdf_hand(p))``
inside the hand. Two hand models are covered:

* PHRIT (:class:`phrit.layer.model.HandModel`): ``sdf_hand`` is :meth:`HandModel.sdf`,
differentiable
  with respect to the keypoints; :func:`push_out` optimises the 21 keypoints directly;
* a MANO-format LBS layer (:class:`phrit.mano.ManoLayer`): a mesh model has no signed distance,
  so one is built from its posed mesh at every step (:func:`mesh_signed_distance`: libigl's
  closest points and winding-number sign, the gradient flowing through the closest points'
  barycentric blend of the vertices); :func:`push_out_lbs` optimises its full pose and
  translation against the same terms.

Both minimise, with Adam,

    penetration_weight · (mean_p depth(p)² + hand_weight · mean_v depth_obj(v)²)
        + mean_k |k - k₀|² + bone_weight · mean_b (|b| - |b₀|)²

in mm² (:func:`penetration_loss`, :func:`keypoint_prior`): ``p`` the object's surface points,
``v`` the hand's mesh vertices and ``depth_obj(v) = max(0, -sdf_obj(v))`` their depth in the
object (the term that keeps a thin finger from being pushed *through* an object whose surface
has passed its midline, where the object points' gradients point the wrong way), ``k`` the
hand's 21 keypoints, ``k₀`` the start keypoints, ``b`` the 20 bones
(:func:`phrit.layer.skeleton.bone_lengths`). Object points more than :data:`NEAR_HAND` outside the
hand mesh's bounding box, and vertices outside the object's box, are not evaluated (their
depth is 0).

Objects (:class:`Sphere`, :class:`Box`, :class:`MeshObject`, :func:`cylinder`) have a signed
distance (negative inside), area-uniform surface samples, a bounding box, a support function
(for :func:`place_object`) and a triangle mesh for pictures. Everything is in metres; the
reports (:class:`ContactStats`) in mm and cm³. No Lightning here.
"""

from __future__ import annotations

import abc
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from phrit.conventions import MM_PER_M
from phrit.layer.skeleton import bone_lengths

__all__ = [
    "Box",
    "ContactObject",
    "ContactStats",
    "MeshObject",
    "PushOutResult",
    "Sphere",
    "cylinder",
    "keypoint_prior",
    "mesh_signed_distance",
    "penetration_depth",
    "penetration_loss",
    "place_object",
    "push_out",
    "push_out_lbs",
]

#: Monte-Carlo samples of the penetrating-volume estimate (:func:`intersection_volume`).
VOLUME_POINTS = 20_000
#: Object points farther than this (metres) outside the hand mesh's bounding box are outside
#: the hand: the penetration term skips them.
NEAR_HAND = 0.01


# --- input checks ---------------------------------------------------------------------------
def _vector(value, name: str, size: int = 3) -> np.ndarray:
    """A finite float64 ``(size,)`` vector, or a ValueError naming ``name``."""
    arr = np.asarray(value.detach().cpu() if isinstance(value, Tensor) else value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf ({arr.tolist()})")
    return arr


def _positive(value, name: str) -> float:
    if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


def _non_negative(value, name: str) -> float:
    if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: expected a non-negative finite number, got {value!r}")
    return float(value)


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return value


def _points(points, name: str) -> Tensor:
    """``(N, 3)`` finite floating points (a tensor or array), N ≥ 1, or a ValueError."""
    if isinstance(points, np.ndarray):
        points = torch.as_tensor(points)
    if not isinstance(points, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor or numpy array, got {type(points)}")
    if not points.is_floating_point() or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(
            f"{name}: expected a floating (N, 3) tensor, got {points.dtype} {tuple(points.shape)}"
        )
    if points.shape[0] == 0:
        raise ValueError(f"{name}: no points")
    bad = ~torch.isfinite(points.detach()).all(-1)
    if bad.any():
        raise ValueError(
            f"{name}: non-finite (NaN/inf) point at index {int(bad.nonzero()[0])} "
            f"({int(bad.sum())} point(s) affected)"
        )
    return points


def _keypoints(keypoints, name: str = "keypoints") -> Tensor:
    """``(21, 3)`` (or ``(1, 21, 3)``) finite floating keypoints -> ``(21, 3)`` float64."""
    if isinstance(keypoints, np.ndarray):
        keypoints = torch.as_tensor(keypoints)
    if not isinstance(keypoints, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor or numpy array, got {type(keypoints)}")
    kp = keypoints[0] if keypoints.ndim == 3 and keypoints.shape[0] == 1 else keypoints
    if not kp.is_floating_point() or tuple(kp.shape) != (21, 3):
        raise ValueError(
            f"{name}: expected a floating (21, 3) tensor (one hand), got {keypoints.dtype} "
            f"{tuple(keypoints.shape)}"
        )
    bad = ~torch.isfinite(kp.detach()).all(-1)
    if bad.any():
        raise ValueError(f"{name}: keypoint {int(bad.nonzero()[0])} is not finite (NaN/inf)")
    return kp.detach().to(torch.float64)


# --- objects --------------------------------------------------------------------------------
class ContactObject(abc.ABC):
    """A rigid closed object: ``sdf (N, 3) -> (N,)`` metres, negative inside, in the points'
    dtype, differentiable with respect to the points; ``sample_surface(n, seed) -> (n, 3)``
    float64 area-uniform surface points; ``bounds (2, 3)``; ``support(u)`` the largest
    ``u · (x - centre)`` over the object (unit ``u (3,)``); ``moved(offset)`` a translated copy;
    ``mesh() -> (V, 3), (F, 3)`` a triangle mesh of it (pictures)."""

    name: str
    centre: np.ndarray

    @abc.abstractmethod
    def sdf(self, points: Tensor) -> Tensor:
        """See the class docstring."""

    def sample_surface(self, n: int, seed: int = 0) -> Tensor:
        v, f = self.mesh()
        from phrit.geometry.sampling import sample_surface

        pts, _ = sample_surface(v, f, _count(n, "n"), seed)
        return torch.as_tensor(pts, dtype=torch.float64)

    @property
    def bounds(self) -> np.ndarray:
        v, _ = self.mesh()
        return np.stack([v.min(0), v.max(0)])

    def support(self, direction) -> float:
        u = _vector(direction, "direction")
        v, _ = self.mesh()
        return float(((v - self.centre) @ u).max())

    @abc.abstractmethod
    def moved(self, offset) -> ContactObject:
        """See the class docstring."""

    @abc.abstractmethod
    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """See the class docstring."""


class Sphere(ContactObject):
    """A ball of ``radius`` (metres, > 0) about ``centre (3,)``; the exact SDF
    ``|p - c| - r`` and exactly uniform surface samples."""

    def __init__(self, centre, radius: float, name: str = "sphere") -> None:
        self.centre = _vector(centre, "centre")
        self.radius = _positive(radius, "radius")
        self.name = name

    def sdf(self, points: Tensor) -> Tensor:
        p = _points(points, "points")
        c = torch.as_tensor(self.centre, dtype=p.dtype, device=p.device)
        return torch.linalg.vector_norm(p - c, dim=-1) - self.radius

    def sample_surface(self, n: int, seed: int = 0) -> Tensor:
        d = np.random.default_rng(seed).normal(size=(_count(n, "n"), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return torch.as_tensor(self.centre + self.radius * d)

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.centre - self.radius, self.centre + self.radius])

    def support(self, direction) -> float:
        _vector(direction, "direction")
        return self.radius

    def moved(self, offset) -> Sphere:
        return Sphere(self.centre + _vector(offset, "offset"), self.radius, self.name)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        import trimesh

        m = trimesh.creation.icosphere(subdivisions=4, radius=self.radius)
        return np.asarray(m.vertices) + self.centre, np.asarray(m.faces, dtype=np.int64)


class Box(ContactObject):
    """An axis-aligned box about ``centre (3,)`` with ``half_extents (3,)`` (metres, > 0); the
    exact SDF (``|max(q, 0)| + min(max_i q_i, 0)``, ``q = |p - c| - h``)."""

    def __init__(self, centre, half_extents, name: str = "box") -> None:
        self.centre = _vector(centre, "centre")
        h = _vector(half_extents, "half_extents")
        if (h <= 0).any():
            raise ValueError(f"half_extents: expected positive values, got {h.tolist()}")
        self.half_extents = h
        self.name = name

    def sdf(self, points: Tensor) -> Tensor:
        p = _points(points, "points")
        c = torch.as_tensor(self.centre, dtype=p.dtype, device=p.device)
        h = torch.as_tensor(self.half_extents, dtype=p.dtype, device=p.device)
        q = (p - c).abs() - h
        outside = torch.linalg.vector_norm(q.clamp_min(0), dim=-1)
        return outside + q.max(-1).values.clamp_max(0)

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.centre - self.half_extents, self.centre + self.half_extents])

    def support(self, direction) -> float:
        return float(np.abs(_vector(direction, "direction")) @ self.half_extents)

    def moved(self, offset) -> Box:
        return Box(self.centre + _vector(offset, "offset"), self.half_extents, self.name)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        import trimesh

        m = trimesh.creation.box(extents=2 * self.half_extents)
        return np.asarray(m.vertices) + self.centre, np.asarray(m.faces, dtype=np.int64)


class MeshObject(ContactObject):
    """A closed, outward-oriented triangle mesh ``vertices (V, 3)``, ``faces (F, 3)``; its SDF
    is :func:`mesh_signed_distance` (libigl's exact distance, winding-number sign);
    ``centre`` the vertex mean."""

    def __init__(self, vertices, faces, name: str = "mesh") -> None:
        from phrit.geometry.winding import check_closed
        from phrit.util.arrays import as_mesh_arrays

        v, f = as_mesh_arrays(vertices, faces, name)
        check_closed(v, f, name)
        self.vertices, self.faces, self.name = v, f, name
        self.centre = v.mean(0)

    def sdf(self, points: Tensor) -> Tensor:
        p = _points(points, "points")
        v = torch.as_tensor(self.vertices, dtype=p.dtype, device=p.device)
        return mesh_signed_distance(p, v, self.faces)

    def moved(self, offset) -> MeshObject:
        return MeshObject(self.vertices + _vector(offset, "offset"), self.faces, self.name)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices, self.faces


def cylinder(
    centre, axis, radius: float, height: float, sections: int = 48, name: str = "cylinder"
) -> MeshObject:
    """A closed cylinder mesh (``trimesh.creation.cylinder``: ``sections`` sides, capped) of
    ``radius`` and ``height`` (metres) about ``centre (3,)``, its axis along ``axis (3,)``."""
    import trimesh

    c = _vector(centre, "centre")
    a = _vector(axis, "axis")
    if np.linalg.norm(a) == 0:
        raise ValueError("axis: expected a non-zero direction, got (0, 0, 0)")
    m = trimesh.creation.cylinder(
        radius=_positive(radius, "radius"),
        height=_positive(height, "height"),
        sections=_count(sections, "sections"),
    )
    rot = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], a / np.linalg.norm(a))[:3, :3]
    return MeshObject(np.asarray(m.vertices) @ rot.T + c, m.faces, name)


# --- terms ----------------------------------------------------------------------------------
def penetration_depth(sdf: Tensor) -> Tensor:
    """How deep each point lies inside: ``max(0, -sdf)``, any shape, same units."""
    return (-sdf).clamp_min(0)


def penetration_loss(sdf: Tensor, total: int | None = None) -> Tensor:
    """``Σ depth² / total`` (mm²) of signed distances ``sdf (N,)`` metres: a scalar. ``total``
    (default N) is the size of the point set ``sdf`` was taken from, when only the points that
    can be inside were evaluated (the rest have depth 0): the mean depth² over that set."""
    n = sdf.shape[0] if total is None else total
    return (penetration_depth(sdf) * MM_PER_M).square().sum() / max(n, 1)


def _in_box(points: Tensor, lo, hi, margin: float = 0.0) -> Tensor:
    """``(N,)`` bool: points ``(N, 3)`` inside the box ``[lo, hi]`` grown by ``margin``."""
    p = points.detach()
    lo = torch.as_tensor(np.asarray(lo) - margin, dtype=p.dtype, device=p.device)
    hi = torch.as_tensor(np.asarray(hi) + margin, dtype=p.dtype, device=p.device)
    return ((p >= lo) & (p <= hi)).all(-1)


def _contact_loss(hand_sdf, points: Tensor, verts: Tensor, obj: ContactObject, hand_weight):
    """``penetration_loss`` of the object points in the hand (``hand_sdf (M, 3) -> (M,)``,
    evaluated only at points within :data:`NEAR_HAND` of the hand's box) plus ``hand_weight``
    times that of the hand's vertices ``(V, 3)`` in the object (evaluated only in the object's
    box): both means over all points."""
    v = verts.detach()
    near = _in_box(points, v.min(0).values.cpu().numpy(), v.max(0).values.cpu().numpy(), NEAR_HAND)
    loss = penetration_loss(hand_sdf(points[near]), len(points)) if near.any() else verts.sum() * 0
    inside = _in_box(verts, *obj.bounds)
    if inside.any():
        loss = loss + hand_weight * penetration_loss(obj.sdf(verts[inside]), len(verts))
    return loss


def keypoint_prior(keypoints: Tensor, start: Tensor, bone_weight: float = 1.0) -> Tensor:
    """``mean_k |k - k₀|² + bone_weight · mean_b (|b| - |b₀|)²`` (mm²) of keypoints
    ``(21, 3)`` against the start keypoints ``(21, 3)`` (metres): a scalar."""
    move = (keypoints - start).square().sum(-1).mean()
    bones = (bone_lengths(keypoints) - bone_lengths(start)).square().mean()
    return (move + bone_weight * bones) * MM_PER_M**2


def mesh_signed_distance(points: Tensor, vertices: Tensor, faces) -> Tensor:
    """Signed distance ``(N,)`` of points ``(N, 3)`` to the triangle mesh ``vertices (V, 3)``,
    ``faces (F, 3)`` (metres, negative inside; libigl's closest points and fast-winding-number
    sign). Differentiable with respect to ``points`` and ``vertices``: each point's distance is
    to its closest point written as the barycentric blend of its face's vertices (the face and
    weights held fixed), ``±|p - Σ_k w_k v_k|``, floored at 1 nm (a finite gradient on the
    surface)."""
    import igl

    p = _points(points, "points")
    f = np.ascontiguousarray(np.asarray(torch.as_tensor(faces).cpu(), dtype=np.int64))
    v = np.ascontiguousarray(vertices.detach().cpu().numpy(), dtype=np.float64)
    q = np.ascontiguousarray(p.detach().cpu().numpy(), dtype=np.float64)
    s, face, closest = igl.signed_distance(q, v, f, igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)[
        :3
    ]
    tri = v[f[face]]  # (N, 3, 3)
    e0, e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], closest - tri[:, 0]
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (e2 * e0).sum(1), (e2 * e1).sum(1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-30)
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    bary = torch.as_tensor(np.stack([1 - b1 - b2, b1, b2], 1), dtype=vertices.dtype)
    corners = vertices[torch.as_tensor(f[face], device=vertices.device)]  # (N, 3, 3)
    c = (bary.to(vertices.device)[..., None] * corners).sum(1)
    dist = (p.to(vertices.dtype) - c).square().sum(-1).clamp_min(1e-18).sqrt()
    sign = torch.as_tensor(np.where(s < 0, -1.0, 1.0), dtype=dist.dtype, device=dist.device)
    return sign * dist


# --- measurement ----------------------------------------------------------------------------
@dataclass
class ContactStats:
    """Penetration of an object into a hand: ``max_depth_mm`` and ``mean_depth_mm`` over the
    object's surface points inside the hand by the hand model's signed distance (0 where none
    is), ``penetrating`` how many of them; ``hand_depth_mm`` the other way round, the largest
    depth of the hand's mesh vertices inside the object (``-obj.sdf``); ``volume_cm3`` the
    volume inside both (:func:`intersection_volume`)."""

    max_depth_mm: float
    mean_depth_mm: float
    penetrating: int
    hand_depth_mm: float
    volume_cm3: float


@dataclass
class PushOutResult:
    """:func:`push_out` / :func:`push_out_lbs`: ``keypoints (21, 3)`` after, float64;
    ``before`` / ``after`` :class:`ContactStats`; ``displacement_mm`` the mean keypoint
    displacement; ``seconds`` the optimisation's wall time, ``seconds_per_step`` its median
    step; ``vertices_before`` / ``vertices_after (V, 3)`` and ``faces (F, 3)`` the hand's mesh
    (numpy, for pictures)."""

    keypoints: Tensor
    before: ContactStats
    after: ContactStats
    displacement_mm: float
    seconds: float
    seconds_per_step: float
    steps: int
    vertices_before: np.ndarray
    vertices_after: np.ndarray
    faces: np.ndarray


def intersection_volume(inside_hand, obj: ContactObject, hand_bounds: np.ndarray, n: int, seed=0):
    """The volume (cm³) inside both the hand and the object, by Monte Carlo: ``n`` uniform
    points in the intersection of the object's and the hand's bounding boxes
    (``hand_bounds (2, 3)``), the fraction inside both (``inside_hand (n, 3) float64 tensor ->
    (n,) bool`` and ``obj.sdf < 0``) times the box's volume. Its standard error is
    ``V_box √(q (1 - q) / n)`` for the fraction ``q``."""
    lo = np.maximum(obj.bounds[0], hand_bounds[0])
    hi = np.minimum(obj.bounds[1], hand_bounds[1])
    if (hi <= lo).any():
        return 0.0
    rng = np.random.default_rng(seed)
    pts = torch.as_tensor(rng.uniform(lo, hi, size=(_count(n, "n"), 3)))
    both = (obj.sdf(pts) < 0) & inside_hand(pts).cpu()
    return float(both.double().mean()) * float(np.prod(hi - lo)) * 1e6


def _stats(sdf: Tensor, obj: ContactObject, vertices: np.ndarray, volume_cm3: float):
    """:class:`ContactStats` of the hand SDF ``(N,)`` at the object's points and the hand's
    mesh vertices ``(V, 3)``."""
    depth = penetration_depth(sdf.detach().double()) * MM_PER_M
    inside = depth > 0
    hand = penetration_depth(obj.sdf(torch.as_tensor(vertices, dtype=torch.float64)))
    return ContactStats(
        max_depth_mm=float(depth.max()),
        mean_depth_mm=float(depth[inside].mean()) if inside.any() else 0.0,
        penetrating=int(inside.sum()),
        hand_depth_mm=float(hand.max()) * MM_PER_M,
        volume_cm3=volume_cm3,
    )


def _bounds(vertices: np.ndarray) -> np.ndarray:
    return np.stack([vertices.min(0), vertices.max(0)])


def _check_options(steps, lr, penetration_weight, hand_weight, bone_weight, volume_points):
    _count(steps, "steps")
    _positive(lr, "lr")
    _positive(penetration_weight, "penetration_weight")
    _non_negative(hand_weight, "hand_weight")
    _non_negative(bone_weight, "bone_weight")
    _count(volume_points, "volume_points")


def _optimise(groups: list[tuple[Tensor, float]], loss_fn, steps: int) -> list[float]:
    """Adam on the ``(parameter, learning rate)`` groups, each rate decayed from its value to
    a tenth of it along a half cosine over ``steps``; returns the step times (s)."""
    opt = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in groups])
    times = []
    for step in range(steps):
        t0 = time.perf_counter()
        scale = 0.1 + 0.45 * (1 + math.cos(math.pi * step / steps))
        for group, (_, lr) in zip(opt.param_groups, groups, strict=True):
            group["lr"] = lr * scale
        opt.zero_grad(set_to_none=True)
        loss_fn().backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return times


def _hand_sdf(layer, points: Tensor, kp: Tensor, gamma, is_left, checks: bool) -> Tensor:
    """:meth:`HandModel.sdf` of one hand: points ``(N, 3)``, keypoints ``(21, 3)`` -> ``(N,)``."""
    x = points.to(layer.dtype)[None]
    return layer.sdf(x, kp[None], gamma, is_left, sanity_checks=checks)[0]


def _phrit_state(layer, kp, points, obj, gamma, is_left, volume_points, seed, checks):
    """Stats and vertices ``(V, 3)`` of the PHRIT hand at keypoints ``(21, 3)``."""
    with torch.no_grad():
        out = layer(kp[None].to(layer.dtype), gamma, is_left, sanity_checks=checks)
        verts = out.vertices[0].double().numpy()

        def inside(q: Tensor) -> Tensor:
            step = layer.SDF_CHUNK_POINTS
            d = [
                _hand_sdf(layer, q[i : i + step], kp, gamma, is_left, False)
                for i in range(0, len(q), step)
            ]
            return torch.cat(d) < 0

        vol = intersection_volume(inside, obj, _bounds(verts), volume_points, seed)
        sdf = _hand_sdf(layer, points, kp, gamma, is_left, False)
    faces = out.faces if out.faces.ndim == 2 else out.faces[0]
    return _stats(sdf, obj, verts, vol), verts, faces.numpy()


def push_out(
    layer,
    keypoints: Tensor,
    object_points: Tensor,
    steps: int,
    obj: ContactObject,
    *,
    gamma: Tensor | None = None,
    is_left: bool = False,
    lr: float = 3e-4,
    penetration_weight: float = 1e4,
    hand_weight: float = 1.0,
    bone_weight: float = 1.0,
    volume_points: int = VOLUME_POINTS,
    seed: int = 0,
) -> PushOutResult:
    """Push a PHRIT hand out of an object by optimising its keypoints.

    Minimises the module docstring's objective over the 21 keypoints ``k`` with Adam
    (``steps`` steps, learning rate ``lr`` metres decayed to a tenth): the depth of the
    object's surface points from the layer's :meth:`~phrit.layer.model.HandModel.sdf`, that of the
    layer's output vertices from ``obj.sdf``.

    Args:
        layer: a :class:`phrit.layer.model.HandModel`.
        keypoints: ``(21, 3)`` or ``(1, 21, 3)`` start keypoints ``k₀``, metres.
        object_points: ``(N, 3)`` points on the object's surface (``obj.sample_surface``).
        steps: Adam steps (≥ 1).
        obj: the object (its inside test for the penetrating volume).
        gamma: ``(1, S)`` shape code or None (the mean one). is_left: a left hand.
        volume_points: Monte-Carlo points of the volume estimate (:func:`intersection_volume`:
            points in the box shared by the object and the hand's mesh, inside the object
            (``obj.sdf < 0``) and inside the hand (``layer.sdf < 0``)), ``seed`` their draw.

    Returns:
        :class:`PushOutResult` (depths from ``object_points``, before and after).
    """
    _check_options(steps, lr, penetration_weight, hand_weight, bone_weight, volume_points)
    start = _keypoints(keypoints)
    pts = _points(object_points, "object_points").detach().to(torch.float64)
    before, v0, faces = _phrit_state(
        layer, start, pts, obj, gamma, is_left, volume_points, seed, True
    )
    kp = start.clone().requires_grad_(True)

    def loss() -> Tensor:
        verts = layer(kp[None], gamma, is_left, sanity_checks=False).vertices[0].double()
        pen = _contact_loss(
            lambda q: _hand_sdf(layer, q, kp, gamma, is_left, False), pts, verts, obj, hand_weight
        )
        return penetration_weight * pen + keypoint_prior(kp, start, bone_weight)

    with layer.frozen():  # the weights' gradients unneeded; the fused kernel's backward serves
        times = _optimise([(kp, lr)], loss, steps)
    kp = kp.detach()
    after, v1, _ = _phrit_state(layer, kp, pts, obj, gamma, is_left, volume_points, seed, False)
    return PushOutResult(
        keypoints=kp,
        before=before,
        after=after,
        displacement_mm=float((kp - start).norm(dim=-1).mean()) * MM_PER_M,
        seconds=float(sum(times)),
        seconds_per_step=float(np.median(times)),
        steps=steps,
        vertices_before=v0,
        vertices_after=v1,
        faces=faces,
    )


def _lbs_state(mano, pose, betas, trans, is_left, points, obj, volume_points, seed):
    """Stats, vertices ``(V, 3)`` and faces of the LBS hand of one parameter set."""
    from phrit.geometry.winding import winding_number

    with torch.no_grad():
        out = mano(pose=pose, betas=betas, transl=trans, is_left=is_left)
    verts = out.vertices[0].double()
    faces = mano.faces(is_left).cpu().numpy()
    v = verts.numpy()

    def inside(q: Tensor) -> Tensor:
        return torch.as_tensor(winding_number(v, faces, q.numpy()) > 0.5)

    vol = intersection_volume(inside, obj, _bounds(v), volume_points, seed)
    sdf = mesh_signed_distance(points, verts, faces)
    return _stats(sdf, obj, v, vol), v, faces, out.keypoints[0].double()


def push_out_lbs(
    mano,
    params: dict,
    object_points: Tensor,
    steps: int,
    obj: ContactObject,
    *,
    is_left: bool = False,
    lr: float = 3e-4,
    lever: float = 0.04,
    penetration_weight: float = 1e4,
    hand_weight: float = 1.0,
    bone_weight: float = 1.0,
    volume_points: int = VOLUME_POINTS,
    seed: int = 0,
) -> PushOutResult:
    """:func:`push_out` for a MANO-format LBS hand: the same objective and optimiser over its
    full pose ``(1, 48)`` (learning rate ``lr / lever`` radians) and translation ``(1, 3)``
    (``lr`` metres), the shape fixed; ``k`` its output keypoints, ``k₀`` those at the start.
    The hand's SDF is rebuilt from its posed mesh every step (:func:`mesh_signed_distance`).

    Args:
        mano: a :class:`phrit.mano.ManoLayer`.
        params: ``{'pose' (1, 48), 'betas' (1, S), 'trans' (1, 3)}`` (registration form, e.g.
            :meth:`phrit.mano.fit.ManoFit.params`).
        The rest: as :func:`push_out` (the volume's hand inside test: the mesh's winding
        number > ½).
    """
    _check_options(steps, lr, penetration_weight, hand_weight, bone_weight, volume_points)
    _positive(lever, "lever")
    if not isinstance(params, dict) or not {"pose", "betas", "trans"} <= set(params):
        raise ValueError("params: expected a dict with 'pose', 'betas' and 'trans'")
    dt = mano.dtype
    pose0 = torch.as_tensor(params["pose"], dtype=dt).reshape(1, -1).detach()
    betas = torch.as_tensor(params["betas"], dtype=dt).reshape(1, -1).detach()
    trans0 = torch.as_tensor(params["trans"], dtype=dt).reshape(1, 3).detach()
    for name, t in (("pose", pose0), ("betas", betas), ("trans", trans0)):
        if not torch.isfinite(t).all():
            raise ValueError(f"params: {name!r} contains NaN or inf")
    pts = _points(object_points, "object_points").detach().to(torch.float64)
    state = (is_left, pts, obj, volume_points, seed)
    before, v0, faces, start = _lbs_state(mano, pose0, betas, trans0, *state)
    pose, trans = pose0.clone().requires_grad_(True), trans0.clone().requires_grad_(True)

    def loss() -> Tensor:
        out = mano(pose=pose, betas=betas, transl=trans, is_left=is_left)
        verts = out.vertices[0].double()
        pen = _contact_loss(
            lambda q: mesh_signed_distance(q, verts, faces), pts, verts, obj, hand_weight
        )
        prior = keypoint_prior(out.keypoints[0].double(), start, bone_weight)
        return penetration_weight * pen + prior

    times = _optimise([(pose, lr / lever), (trans, lr)], loss, steps)
    after, v1, _, kp = _lbs_state(mano, pose.detach(), betas, trans.detach(), *state)
    return PushOutResult(
        keypoints=kp,
        before=before,
        after=after,
        displacement_mm=float((kp - start).norm(dim=-1).mean()) * MM_PER_M,
        seconds=float(sum(times)),
        seconds_per_step=float(np.median(times)),
        steps=steps,
        vertices_before=v0,
        vertices_after=v1,
        faces=faces,
    )


def place_object(
    obj: ContactObject,
    hand_vertices,
    anchor,
    direction,
    depth: float,
    iters: int = 20,
) -> ContactObject:
    """Move ``obj`` along ``direction (3,)`` onto the point ``anchor (3,)`` until the hand's
    mesh ``hand_vertices (V, 3)`` is ``depth`` metres inside it (the largest ``-obj.sdf`` of
    the vertices).

    The object's extreme point towards ``-direction`` is put at ``anchor + s · direction``;
    ``s`` is the first of 2 cm, 1.9 cm, ..., -2 cm (outside in) where the depth reaches
    ``depth``, refined by bisection against the step before it (``iters`` halvings). A
    ValueError when the object does not reach ``depth`` in that range, or is that deep
    already at 2 cm.
    """
    _positive(depth, "depth")
    u = _vector(direction, "direction")
    if np.linalg.norm(u) == 0:
        raise ValueError("direction: expected a non-zero direction, got (0, 0, 0)")
    u = u / np.linalg.norm(u)
    a = _vector(anchor, "anchor")
    verts = _points(hand_vertices, "hand_vertices").detach().cpu().to(torch.float64)
    reach = obj.support(-u)

    def at(s: float) -> tuple[ContactObject, float]:
        moved = obj.moved(a + (s + reach) * u - obj.centre)
        return moved, float(penetration_depth(moved.sdf(verts)).max())

    grid = np.arange(0.02, -0.02 - 1e-9, -0.001)  # outside -> inside, 1 mm apart
    deep = next((i for i, g in enumerate(grid) if at(g)[1] >= depth), None)
    where = f"the {obj.name} at the anchor {np.round(a, 4).tolist()}"
    if deep is None:
        raise ValueError(
            f"place_object: the hand is nowhere {depth * 1e3:.1f} mm inside {where} "
            "within 2 cm along the direction"
        )
    if deep == 0:
        raise ValueError(
            f"place_object: the hand is {depth * 1e3:.1f} mm inside {where} already 2 cm "
            "out along the direction (another part of the hand is in the way)"
        )
    lo, hi = grid[deep], grid[deep - 1]
    for _ in range(_count(iters, "iters")):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if at(mid)[1] >= depth else (lo, mid)
    return at(lo)[0]
