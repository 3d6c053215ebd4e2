"""Readers and writers of the real datasets' file formats (metres in, metres out).

The open hand world exports its data with these writers and every task reads real data and
world data with these readers, so both run the same code path. Each reader reads its file
fully and checks it; a missing path raises :class:`FileNotFoundError`, anything corrupt a
:class:`ValueError` naming the file and the field. Writers are atomic.

* :mod:`~phrit.formats.ply` -- PLY meshes / point clouds (ascii, binary LE / BE).
* :mod:`~phrit.formats.mano_model` -- MANO model pickles, read without chumpy and without
  running arbitrary pickle globals.
* :mod:`~phrit.formats.mano_scans` -- the MANO scans + registrations archive layout.
* :mod:`~phrit.formats.yt3d` -- YouTube 3D Hands JSON (pixel units, see the module).
* :mod:`~phrit.formats.freihand` -- FreiHAND JSON annotations and image paths (and our optional
  ``{split}_is_left.json``: the open hand world's left hands).
* :mod:`~phrit.formats.dhm` -- DeepHandMesh hand model, keypoints, cameras, scans.
"""

from phrit.formats.dhm import (
    DHMCameras,
    DHMHandModel,
    DHMKeypoints,
    DHMSkeleton,
    read_dhm_hand_model,
    read_dhm_keypoints,
    read_krt,
    write_dhm_hand_model,
    write_dhm_keypoints,
    write_krt,
)
from phrit.formats.freihand import FreiHANDSet, read_freihand, write_freihand
from phrit.formats.mano_model import (
    ManoModelData,
    RefusedGlobalError,
    load_mano_model,
    load_pickle,
    save_mano_model,
)
from phrit.formats.mano_scans import (
    Registration,
    ScanRecord,
    list_mano_scans,
    read_registration,
    write_registration,
    write_scan,
)
from phrit.formats.ply import PlyMesh, read_ply, write_ply
from phrit.formats.yt3d import YT3DSet, read_yt3d, write_yt3d

__all__ = [
    "DHMCameras",
    "DHMHandModel",
    "DHMKeypoints",
    "DHMSkeleton",
    "FreiHANDSet",
    "ManoModelData",
    "PlyMesh",
    "RefusedGlobalError",
    "Registration",
    "ScanRecord",
    "YT3DSet",
    "list_mano_scans",
    "load_mano_model",
    "load_pickle",
    "read_dhm_hand_model",
    "read_dhm_keypoints",
    "read_freihand",
    "read_krt",
    "read_ply",
    "read_registration",
    "read_yt3d",
    "save_mano_model",
    "write_dhm_hand_model",
    "write_dhm_keypoints",
    "write_freihand",
    "write_krt",
    "write_ply",
    "write_registration",
    "write_scan",
    "write_yt3d",
]
