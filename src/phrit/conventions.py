"""The one table of hand conventions that every module shares (docs/design.md §1).

Units are metres everywhere inside the code; metrics are reported in millimetres
(:data:`MM_PER_M`). Models are right hands; left hands are mirrored by x -> -x.

Keypoints (21) follow the OpenPose / FreiHAND order::

    0 wrist
    1-4   thumb  (CMC, MCP, IP, tip)
    5-8   index  (MCP, PIP, DIP, tip)
    9-12  middle
    13-16 ring
    17-20 pinky

Bone ``j`` (j = 1..20) runs from ``KEYPOINT_PARENTS[j]`` to keypoint ``j``; arrays over bones
have length 20 and hold bone ``j`` at index ``j - 1``. Palmar bones are {1, 5, 9, 13, 17};
the other 15 are finger bones at levels 0/1/2 (level 2 ends at the tip).

Parts (16) follow MANO's joint order: part 0 is the palm (frame = bone 9, the middle palmar
bone); part k >= 1 is the segment that starts at MANO joint k, e.g. part 1 "index1" is bone 6
(index MCP -> PIP) and part 13 "thumb1" is bone 2 (thumb CMC -> MCP).
"""

from __future__ import annotations

import numpy as np

MM_PER_M = 1000.0

NUM_KEYPOINTS = 21
NUM_BONES = 20
NUM_PARTS = 16
NUM_MANO_JOINTS = 16

FINGERS = ("thumb", "index", "middle", "ring", "pinky")

KEYPOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)  # fmt: skip

#: parent(j) = 0 for j in {1, 5, 9, 13, 17}, else j - 1; the wrist has none (-1).
KEYPOINT_PARENTS = np.array([-1] + [0 if j % 4 == 1 else j - 1 for j in range(1, 21)])

#: Bone j (index j - 1) runs from BONE_START[j - 1] to BONE_END[j - 1] = j.
BONE_END = np.arange(1, NUM_BONES + 1)
BONE_START = KEYPOINT_PARENTS[1:].copy()

#: Palmar bones ordered thumb -> pinky (bone numbers = their end keypoints).
PALMAR_BONES = np.array([1, 5, 9, 13, 17])
#: The middle palmar bone; its frame B_9 is the palm's local coordinate system.
MIDDLE_PALMAR_BONE = 9

#: Keypoints of each finger, base to tip: FINGER_KEYPOINTS[f] = [4f+1, 4f+2, 4f+3, 4f+4].
FINGER_KEYPOINTS = np.arange(1, 21).reshape(5, 4)
#: Finger bones of each finger at levels 0, 1, 2 (bone numbers).
FINGER_BONES = FINGER_KEYPOINTS[:, 1:]

#: Per bone (index j - 1): its finger 0..4 and its level, -1 for the palmar bone, else 0..2.
BONE_FINGER = (BONE_END - 1) // 4
BONE_LEVEL = (BONE_END - 1) % 4 - 1

# --- MANO-format files ------------------------------------------------------------------
MANO_JOINT_NAMES = (
    "wrist",
    "index1", "index2", "index3",
    "middle1", "middle2", "middle3",
    "pinky1", "pinky2", "pinky3",
    "ring1", "ring2", "ring3",
    "thumb1", "thumb2", "thumb3",
)  # fmt: skip
MANO_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])

#: 16 MANO joints + 5 tips (appended thumb, index, middle, ring, pinky) -> 21 OpenPose keypoints:
#: ``keypoints = mano21[:, MANO21_TO_OPENPOSE]``.
MANO21_TO_OPENPOSE = np.array(
    [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20]
)
#: Tip vertex ids of the real MANO right hand (manopth / manotorch), thumb -> pinky.
MANO_RIGHT_TIP_VERTEX_IDS = np.array([745, 317, 444, 556, 673])
#: The OpenPose keypoint at which each MANO joint sits.
MANO_JOINT_TO_KEYPOINT = np.argsort(MANO21_TO_OPENPOSE)[:NUM_MANO_JOINTS]

# --- Parts ------------------------------------------------------------------------------
PART_NAMES = MANO_JOINT_NAMES
#: The bone whose frame is each part's local coordinate system LCS_i (palm: bone 9). For a
#: finger part it is the segment starting at the part's MANO joint, i.e. the bone ending at
#: the keypoint after that joint.
PART_BONE = np.array([MIDDLE_PALMAR_BONE] + [MANO_JOINT_TO_KEYPOINT[k] + 1 for k in range(1, 16)])
#: Finger 0..4 of each part (-1 for the palm) and its level 0..2 (-1 for the palm).
PART_FINGER = np.array([-1] + [BONE_FINGER[b - 1] for b in PART_BONE[1:]])
PART_LEVEL = np.array([-1] + [BONE_LEVEL[b - 1] for b in PART_BONE[1:]])
#: The part each finger bone drives (-1 for palmar bones, which belong to the palm).
BONE_PART = np.full(NUM_BONES, -1)
BONE_PART[PART_BONE[1:] - 1] = np.arange(1, NUM_PARTS)


def part_table() -> list[dict]:
    """One row per part: index, name, LCS bone, its start/end keypoints, finger, level."""
    rows = []
    for i in range(NUM_PARTS):
        bone = int(PART_BONE[i])
        rows.append(
            {
                "part": i,
                "name": PART_NAMES[i],
                "bone": bone,
                "keypoints": (int(BONE_START[bone - 1]), int(BONE_END[bone - 1])),
                "finger": FINGERS[PART_FINGER[i]] if i else "palm",
                "level": int(PART_LEVEL[i]),
            }
        )
    return rows
