"""The WebXR generic right hand as a closed, part-labelled template (SPEC §4).

Source: ``data/webxr-generic-hand/right.glb`` from the npm package
``@webxr-input-profiles/assets@1.0.20`` (MIT). The glTF mesh carries UV-seam duplicate vertices;
welding identical positions gives 1,159 vertices and 2,314 faces, closed and of genus 0, in metres.

The 25 WebXR joints fold into the 16 parts of SPEC §1 (MANO joint order):

* ``wrist`` and the four finger ``*-metacarpal`` joints -> part 0 (palm);
* ``thumb-metacarpal`` / ``thumb-phalanx-proximal`` / ``thumb-phalanx-distal`` -> thumb1/2/3;
* ``<finger>-phalanx-proximal`` / ``-intermediate`` / ``-distal`` -> <finger>1/2/3;
* ``*-tip`` joints -> the finger's distal part (3).

Keypoints (OpenPose order) are joint positions: wrist; thumb-metacarpal (CMC),
thumb-phalanx-proximal (MCP), thumb-phalanx-distal (IP), thumb-tip; for the other fingers
phalanx-proximal (MCP), -intermediate (PIP), -distal (DIP), -tip.

WebXR joint frames have the bone along local -Z and local +Y out of the back of the hand, so a
joint flexes (towards the palm) by a rotation about its local -X axis and abducts about local Y.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib
from scipy.spatial.transform import Rotation

from phrit.conventions import FINGERS, MANO_JOINT_TO_KEYPOINT, NUM_KEYPOINTS, NUM_PARTS

ASSET_DIR = Path(__file__).resolve().parents[3] / "data" / "webxr-generic-hand"
RIGHT_GLB = ASSET_DIR / "right.glb"

_WEBXR_FINGER = {
    "thumb": "thumb",
    "index": "index-finger",
    "middle": "middle-finger",
    "ring": "ring-finger",
    "pinky": "pinky-finger",
}
_PART_INDEX = {
    name: i
    for i, name in enumerate(
        [
            "wrist",
            "index1",
            "index2",
            "index3",
            "middle1",
            "middle2",
            "middle3",
            "pinky1",
            "pinky2",
            "pinky3",
            "ring1",
            "ring2",
            "ring3",
            "thumb1",
            "thumb2",
            "thumb3",
        ]
    )
}


def webxr_keypoint_joints() -> list[str]:
    """The WebXR joint name at each of the 21 OpenPose keypoints."""
    names = ["wrist"]
    for finger in FINGERS:
        w = _WEBXR_FINGER[finger]
        if finger == "thumb":
            names += [f"{w}-metacarpal", f"{w}-phalanx-proximal", f"{w}-phalanx-distal", f"{w}-tip"]
        else:
            names += [
                f"{w}-phalanx-proximal",
                f"{w}-phalanx-intermediate",
                f"{w}-phalanx-distal",
                f"{w}-tip",
            ]
    return names


def webxr_joint_part(name: str) -> int:
    """The part (MANO joint order) that a WebXR joint's skin weight folds into."""
    if name == "wrist":
        return 0
    for finger in FINGERS:
        w = _WEBXR_FINGER[finger]
        if not name.startswith(w + "-"):
            continue
        segment = name[len(w) + 1 :]
        if finger == "thumb":
            levels = {"metacarpal": 1, "phalanx-proximal": 2, "phalanx-distal": 3, "tip": 3}
        else:
            levels = {
                "metacarpal": 0,
                "phalanx-proximal": 1,
                "phalanx-intermediate": 2,
                "phalanx-distal": 3,
                "tip": 3,
            }
        if segment not in levels:
            break
        level = levels[segment]
        return 0 if level == 0 else _PART_INDEX[f"{finger}{level}"]
    raise ValueError(f"unknown WebXR joint name {name!r}")


@dataclass(frozen=True)
class HandTemplate:
    """The welded WebXR hand.

    Shapes: V = 1,159 vertices, F = 2,314 faces, P = 16 parts, K = 21 keypoints.

    Attributes:
        vertices: (V, 3) rest-pose positions, metres.
        faces: (F, 3) int64, outward (counter-clockwise) winding.
        weights: (V, P) skinning weights folded to the 16 parts; rows sum to 1.
        keypoints: (K, 3) rest keypoints, OpenPose order.
        part_rotations: (P, 3, 3) rest orientation of each part's pivot joint (WebXR joint frame:
            bone along -Z, +Y dorsal); part 0 uses the wrist joint.
        part_pivots: (P, 3) each part's pivot (its MANO joint): keypoints[MANO_JOINT_TO_KEYPOINT].
    """

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    keypoints: np.ndarray
    part_rotations: np.ndarray
    part_pivots: np.ndarray


def _read_accessor(gltf: pygltflib.GLTF2, index: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    data = gltf.binary_blob()
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    dtype = {
        5120: np.int8,
        5121: np.uint8,
        5122: np.int16,
        5123: np.uint16,
        5125: np.uint32,
        5126: np.float32,
    }[acc.componentType]
    itemsize = np.dtype(dtype).itemsize * ncomp
    stride = view.byteStride or itemsize
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    raw = np.frombuffer(
        data, dtype=np.uint8, count=stride * (acc.count - 1) + itemsize, offset=start
    )
    rows = np.lib.stride_tricks.as_strided(raw, shape=(acc.count, itemsize), strides=(stride, 1))
    out = np.ascontiguousarray(rows).view(dtype).reshape(acc.count, ncomp)
    if acc.normalized and dtype != np.float32:
        out = out.astype(np.float64) / np.iinfo(dtype).max
    return out


def load_webxr_hand(path: str | Path = RIGHT_GLB, weld_tolerance: float = 1e-6) -> HandTemplate:
    """Read the WebXR hand glb and weld it into a closed template (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"WebXR hand asset not found: {path}")
    try:
        gltf = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises assorted errors on corrupt files
        raise ValueError(f"{path}: not a readable glTF binary ({exc})") from exc
    if len(gltf.meshes) != 1 or len(gltf.skins) != 1:
        raise ValueError(f"{path}: expected one skinned mesh, found {len(gltf.meshes)} meshes")
    prim = gltf.meshes[0].primitives[0]
    positions = _read_accessor(gltf, prim.attributes.POSITION).astype(np.float64)
    faces = _read_accessor(gltf, prim.indices).reshape(-1, 3).astype(np.int64)
    joints = _read_accessor(gltf, prim.attributes.JOINTS_0).astype(np.int64)
    jweights = _read_accessor(gltf, prim.attributes.WEIGHTS_0).astype(np.float64)
    skin = gltf.skins[0]
    names = [gltf.nodes[j].name for j in skin.joints]

    # The mesh node and the joints hang directly under an identity "Armature" node.
    for node_id in [*skin.joints, *[i for i, n in enumerate(gltf.nodes) if n.mesh is not None]]:
        node = gltf.nodes[node_id]
        if node.matrix is not None and not np.allclose(node.matrix, np.eye(4).ravel()):
            raise ValueError(f"{path}: node {node.name!r} has a matrix transform; TRS expected")
    positions_j = np.array([gltf.nodes[j].translation for j in skin.joints], dtype=np.float64)
    rotations_j = Rotation.from_quat([gltf.nodes[j].rotation for j in skin.joints]).as_matrix()

    # Fold the 25 joints' weights into 16 parts.
    joint_part = np.array([webxr_joint_part(n) for n in names])
    weights = np.zeros((len(positions), NUM_PARTS))
    np.add.at(weights, (np.arange(len(positions))[:, None], joint_part[joints]), jweights)

    # Weld UV-seam duplicates (identical positions).
    key = np.round(positions / weld_tolerance).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)  # keep the glTF's vertex order for the first occurrence
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    new_index = remap[inverse]
    vertices = positions[first[order]]
    counts = np.bincount(new_index, minlength=len(vertices))[:, None]
    welded_w = np.zeros((len(vertices), NUM_PARTS))
    np.add.at(welded_w, new_index, weights)
    welded_w /= counts
    welded_w /= welded_w.sum(1, keepdims=True)
    faces = new_index[faces]

    name_index = {n: i for i, n in enumerate(names)}
    kp_joints = [name_index[n] for n in webxr_keypoint_joints()]
    keypoints = positions_j[kp_joints]
    assert keypoints.shape == (NUM_KEYPOINTS, 3)
    pivots = keypoints[MANO_JOINT_TO_KEYPOINT]
    rot_index = [name_index["wrist"]] + [kp_joints[k] for k in MANO_JOINT_TO_KEYPOINT[1:]]
    return HandTemplate(
        vertices=vertices,
        faces=faces,
        weights=welded_w,
        keypoints=keypoints,
        part_rotations=rotations_j[rot_index],
        part_pivots=pivots,
    )
