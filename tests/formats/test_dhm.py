"""DeepHandMesh files: hand model (cm / mm -> m), keypoints, KRT cameras, scans."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phrit.formats.dhm import (
    DHM_PTS_JOINT_NAMES,
    DHM_PTS_TO_OPENPOSE,
    DHMCameras,
    DHMHandModel,
    DHMSkeleton,
    dhm_keypoints_path,
    list_dhm_keypoint_frames,
    read_dhm_hand_model,
    read_dhm_keypoints,
    read_dhm_obj,
    read_dhm_poses,
    read_dhm_scan,
    read_dhm_skeleton,
    read_dhm_skinning_weights,
    read_krt,
    write_dhm_hand_model,
    write_dhm_keypoints,
    write_dhm_poses,
    write_dhm_scan,
    write_krt,
)

# A finger chain in DHM's naming; the root (wrist) has the last id, as in DHM's model.
NAMES = ("b_r_index_null", "b_r_index3", "b_r_index2", "b_r_index1", "b_r_wrist")
PARENTS = (1, 2, 3, 4, -1)


def _model(seed: int = 0, nv: int = 20) -> DHMHandModel:
    rng = np.random.default_rng(seed)
    skel = DHMSkeleton(NAMES, PARENTS)
    local = np.tile(np.eye(4), (5, 1, 1))
    local[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(5, 3)) * 0.3).as_matrix()
    local[:, :3, 3] = rng.normal(size=(5, 3)) * 0.03
    glob = np.zeros_like(local)
    for k in (4, 3, 2, 1, 0):  # root first, then down the chain
        glob[k] = local[k] if PARENTS[k] < 0 else glob[PARENTS[k]] @ local[k]
    w = rng.random((nv, 5)) * (rng.random((nv, 5)) > 0.4)
    w[:, 4] += 0.01
    w /= w.sum(1, keepdims=True)
    faces = rng.integers(0, nv, size=(30, 3))
    return DHMHandModel(
        vertices=rng.normal(size=(nv, 3)) * 0.05,
        faces=faces,
        skeleton=skel,
        skinning_weights=w,
        local_pose=local,
        global_pose=glob,
        global_pose_inv=np.linalg.inv(glob),
        uvs=rng.random((nv + 3, 2)),
        face_uvs=rng.integers(0, nv + 3, size=(30, 3)),
    )


def test_hand_model_round_trip_in_metres(tmp_path):
    model = _model()
    folder = write_dhm_hand_model(tmp_path / "hand_model", model)
    assert sorted(p.name for p in folder.iterdir()) == [
        "global_pose.txt",
        "global_pose_inv.txt",
        "hand.obj",
        "local_pose.txt",
        "skeleton.txt",
        "skinning_weight.txt",
    ]
    back = read_dhm_hand_model(folder)
    np.testing.assert_allclose(back.vertices, model.vertices, rtol=1e-14, atol=1e-16)
    np.testing.assert_array_equal(back.faces, model.faces)
    np.testing.assert_array_equal(back.face_uvs, model.face_uvs)
    np.testing.assert_array_equal(back.uvs, model.uvs)
    np.testing.assert_allclose(back.skinning_weights, model.skinning_weights, rtol=1e-15)
    for key in ("local_pose", "global_pose", "global_pose_inv"):
        np.testing.assert_allclose(getattr(back, key), getattr(model, key), atol=1e-15)
    assert back.skeleton.names == NAMES and back.skeleton.root == 4
    np.testing.assert_allclose(back.joints, model.global_pose[:, :3, 3], atol=1e-15)


def test_units_of_hand_written_files(tmp_path):
    (tmp_path / "skeleton.txt").write_text("# name id parent\nb_r_wrist 1 -1\nb_r_index1 0 1\n")
    skel = read_dhm_skeleton(tmp_path / "skeleton.txt")
    assert skel.names == ("b_r_index1", "b_r_wrist") and skel.parents.tolist() == [1, -1]
    (tmp_path / "hand.obj").write_text(
        "# cm\nv 1.0 2.0 3.0\nv 4 5 6\nv 0 0 1\nv 1 1 1\nvt 0.5 0.5\nvt 0 1\nvt 1 1\nvt 1 0\n"
        "f 1/1 2/2 3/3 4/4\n"
    )
    v, f, uv, fuv = read_dhm_obj(tmp_path / "hand.obj")
    np.testing.assert_allclose(v[:2], [[0.01, 0.02, 0.03], [0.04, 0.05, 0.06]])
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3]])  # the quad, fan-triangulated
    np.testing.assert_array_equal(fuv, [[0, 1, 2], [0, 2, 3]])
    (tmp_path / "skinning_weight.txt").write_text(
        "0 b_r_wrist 1.0 \n1 b_r_wrist 0.25 b_r_index1 0.75 \n2 b_r_index1 1 \n3 b_r_wrist 1 \n"
    )
    w = read_dhm_skinning_weights(tmp_path / "skinning_weight.txt", skel, 4)
    np.testing.assert_array_equal(w[1], [0.75, 0.25])
    (tmp_path / "global_pose.txt").write_text(
        "b_r_wrist 1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1 \n"
        "b_r_index1 0 -1 0 0 1 0 0 0 0 0 1 -50 0 0 0 1 \n"
    )
    g = read_dhm_poses(tmp_path / "global_pose.txt", skel)
    np.testing.assert_allclose(g[1, :3, 3], [0.01, 0.02, 0.03])  # mm -> m
    np.testing.assert_allclose(g[0, :3, 3], [0.0, 0.0, -0.05])
    np.testing.assert_array_equal(g[0, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])


def test_keypoints_units_and_openpose_order(tmp_path):
    path = dhm_keypoints_path(tmp_path, 4, 12)
    assert (
        path.relative_to(tmp_path).as_posix() == "annotations/keypoints/subject_4/keypoints0012.pts"
    )
    path.parent.mkdir(parents=True)
    # joint k at (k, 2k, 3k) mm; joint 7 (index1) missing; one left-hand joint (21)
    lines = [f"{k} {k}.0 {2 * k} {3 * k} 0.5 {k % 4}" for k in range(21) if k != 7]
    path.write_text("\n".join(lines + ["21 1 1 1 0.1 2"]) + "\n")
    kp = read_dhm_keypoints(path)
    np.testing.assert_allclose(kp.coords[20], [0.020, 0.040, 0.060])
    assert kp.valid[:21].sum() == 20 and not kp.valid[7] and kp.valid[21] and not kp.valid[22]
    op, op_valid = kp.right_openpose()
    np.testing.assert_allclose(op[:, 0] * 1000, DHM_PTS_TO_OPENPOSE * np.array(op_valid))
    assert DHM_PTS_JOINT_NAMES[DHM_PTS_TO_OPENPOSE[0]] == "b_r_wrist"
    assert DHM_PTS_JOINT_NAMES[DHM_PTS_TO_OPENPOSE[1]] == "b_r_thumb1"  # thumb CMC
    assert DHM_PTS_JOINT_NAMES[DHM_PTS_TO_OPENPOSE[4]] == "b_r_thumb_null"  # thumb tip
    assert DHM_PTS_JOINT_NAMES[DHM_PTS_TO_OPENPOSE[5]] == "b_r_index1"  # index MCP
    assert not op_valid[5]
    coords, valid = kp.to_skeleton(DHMSkeleton(NAMES, PARENTS))
    np.testing.assert_allclose(coords[0], kp.coords[4])  # b_r_index_null is .pts joint 4
    assert valid.tolist() == [True, True, True, False, True]
    assert list_dhm_keypoint_frames(tmp_path, 4) == [12]


def test_keypoints_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    coords = rng.normal(size=(42, 3)) * 0.1
    valid = rng.random(42) > 0.3
    path = write_dhm_keypoints(tmp_path / "k.pts", coords, valid, np.full(42, 0.7), np.arange(42))
    kp = read_dhm_keypoints(path)
    np.testing.assert_array_equal(kp.valid, valid)
    np.testing.assert_allclose(kp.coords[valid], coords[valid], rtol=1e-15)
    np.testing.assert_array_equal(kp.num_views[valid], np.arange(42)[valid])


def test_krt_round_trip_and_projection(tmp_path):
    rot = Rotation.from_rotvec([[0, 0, 0], [0.1, -0.2, 0.3]]).as_matrix()
    K = np.array([[[100.0, 0, 50], [0, 100, 50], [0, 0, 1]]] * 2)
    cams = DHMCameras(
        ["400002", "400004"], K, np.zeros((2, 5)), rot, np.array([[0, 0, 0], [0.1, 0, 0.2]])
    )
    back = read_krt(write_krt(tmp_path / "annotations" / "KRT_512", cams))
    assert back.names == ["400002", "400004"]
    np.testing.assert_allclose(back.t, cams.t, rtol=1e-15)
    np.testing.assert_allclose(back.R, rot, rtol=1e-15)
    uv, z = back.project(np.array([[0.1, 0.2, 1.0]]), "400002")
    np.testing.assert_allclose(uv, [[60.0, 70.0]])
    np.testing.assert_allclose(z, [1.0])
    np.testing.assert_allclose(back.centers[1], -rot[1].T @ cams.t[1])
    text = (tmp_path / "annotations" / "KRT_512").read_text().splitlines()
    assert text[0] == "400002" and text[4] == "0.0 0.0 0.0 0.0 0.0" and text[8] == ""
    assert [float(text[r].split()[3]) for r in (14, 15, 16)] == pytest.approx([100, 0, 200])  # mm


def test_scan_mm_to_metres(tmp_path):
    v = np.array([[0.01, 0.02, 0.03], [0.1, 0, 0], [0, 0.1, 0]])
    path = write_dhm_scan(tmp_path / "000012.ply", v, np.array([[0, 1, 2]]))
    np.testing.assert_allclose(read_dhm_scan(path).vertices, v, rtol=1e-15)
    from phrit.formats.ply import read_ply

    np.testing.assert_allclose(read_ply(path).vertices[0], [10, 20, 30])  # mm on disk


def test_corrupt_hand_model_files(tmp_path):
    folder = write_dhm_hand_model(tmp_path / "hm", _model())
    sw = folder / "skinning_weight.txt"
    good = sw.read_text()
    sw.write_text("\n".join(good.splitlines()[:-1]) + "\n")  # drop the last vertex
    with pytest.raises(
        ValueError, match=r"skinning_weight\.txt: 1 of 20 vertices have no weights \(first: 19\)"
    ):
        read_dhm_hand_model(folder)
    sw.write_text(good.replace("b_r_wrist", "b_r_elbow", 1))
    with pytest.raises(
        ValueError, match=r"skinning_weight\.txt: line \d+: unknown joint 'b_r_elbow'"
    ):
        read_dhm_hand_model(folder)
    sw.write_text(good)
    gp = folder / "global_pose.txt"
    lines = gp.read_text().splitlines()
    gp.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(
        ValueError, match=r"global_pose\.txt: no pose for joint\(s\) \['b_r_index_null'\]"
    ):
        read_dhm_hand_model(folder)


def test_inconsistent_poses_and_bad_skeleton(tmp_path):
    model = _model()
    folder = write_dhm_hand_model(tmp_path / "inv", model)
    bad = model.global_pose_inv.copy()
    bad[2, 0, 3] += 0.01
    write_dhm_poses(folder / "global_pose_inv.txt", bad, model.skeleton)
    with pytest.raises(
        ValueError, match=r"inv: global_pose @ global_pose_inv != I for joint b_r_index2"
    ):
        read_dhm_hand_model(folder)
    folder = write_dhm_hand_model(tmp_path / "fk", model)
    bad = model.local_pose.copy()
    bad[1, 1, 3] += 0.005
    write_dhm_poses(folder / "local_pose.txt", bad, model.skeleton)
    with pytest.raises(ValueError, match=r"fk: global_pose of b_r_index3 is not its parent's"):
        read_dhm_hand_model(folder)
    read_dhm_hand_model(folder, check_kinematics=False)  # opt-out reads it
    (tmp_path / "cyc.txt").write_text("a 0 1\nb 1 0\nc 2 -1\n")
    with pytest.raises(ValueError, match=r"cyc\.txt: the joint hierarchy has a cycle"):
        read_dhm_skeleton(tmp_path / "cyc.txt")
    (tmp_path / "gap.txt").write_text("a 0 -1\nb 2 0\n")
    with pytest.raises(ValueError, match=r"gap\.txt: joint ids must be 0\.\.1"):
        read_dhm_skeleton(tmp_path / "gap.txt")
    with pytest.raises(FileNotFoundError, match="hand_model"):
        read_dhm_hand_model(tmp_path / "hand_model")


def test_corrupt_keypoints_and_krt(tmp_path):
    (tmp_path / "a.pts").write_text("0 1 2 3 0.5 2\n0 1 2 3 0.5 2\n")
    with pytest.raises(ValueError, match=r"a\.pts: line 2: joint 0 listed twice"):
        read_dhm_keypoints(tmp_path / "a.pts")
    (tmp_path / "b.pts").write_text("3 1 2 0.5 2\n")
    with pytest.raises(ValueError, match=r"b\.pts: line 1: expected 'joint_idx x y z"):
        read_dhm_keypoints(tmp_path / "b.pts")
    (tmp_path / "c.pts").write_text("50 1 2 3 0.5 2\n")
    with pytest.raises(ValueError, match=r"c\.pts: line 1: joint index 50 outside \[0, 42\)"):
        read_dhm_keypoints(tmp_path / "c.pts")
    cams = DHMCameras(
        ["400002"], np.array([np.eye(3)]), np.zeros((1, 5)), np.array([np.eye(3)]), np.zeros((1, 3))
    )
    path = write_krt(tmp_path / "KRT_512", cams)
    path.write_text("\n".join(path.read_text().splitlines()[:6]) + "\n")
    with pytest.raises(ValueError, match=r"KRT_512: truncated: camera '400002'"):
        read_krt(path)
    path.write_text("400002\n1 0 0\n0 1 0\n0 0 1\n0 0 0 0 0\n2 0 0 0\n0 1 0 0\n0 0 1 0\n\n")
    with pytest.raises(ValueError, match=r"KRT_512: camera '400002': extrinsic rotation"):
        read_krt(path)
    with pytest.raises(FileNotFoundError, match="KRT_512"):
        read_krt(tmp_path / "nowhere" / "KRT_512")


def test_depth_maps_round_trip_and_reject_other_images(tmp_path):
    from PIL import Image

    from phrit.formats.dhm import dhm_depth_path, read_dhm_depth, write_dhm_depth

    d = np.zeros((3, 5))
    d[1, 2], d[2, 4] = 0.6123, 6.5
    write_dhm_depth(tmp_path / "d.png", d)
    np.testing.assert_allclose(read_dhm_depth(tmp_path / "d.png"), d, atol=5e-5)
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(ValueError, match="rgb.png.*16-bit"):
        read_dhm_depth(tmp_path / "rgb.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="junk.png.*not a readable image"):
        read_dhm_depth(tmp_path / "junk.png")
    with pytest.raises(ValueError, match="negative"):
        write_dhm_depth(tmp_path / "e.png", -np.ones((2, 2)))
    with pytest.raises(ValueError, match="beyond"):
        write_dhm_depth(tmp_path / "e.png", np.full((2, 2), 7.0))
    assert dhm_depth_path("/r", 1, "test", "03_pose", "400002", 7).as_posix() == (
        "/r/depthmaps/subject_1/test/03_pose/cam400002/depth0007.png"
    )
