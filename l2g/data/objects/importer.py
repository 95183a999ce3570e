"""A user's own mesh (.obj, .stl, .ply) read into metres and checked.

The result goes through the same path as every other object: resting poses
(resting.py), collision parts (collision.py) and writing (build.py).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from l2g.data.objects.checks import MeshError, validate_mesh

FORMATS = (".obj", ".stl", ".ply")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}


def load_user_mesh(
    path: str | os.PathLike,
    scale: float | None = None,
    units: str = "m",
    require_watertight: bool = False,
    require_graspable: bool = False,
) -> trimesh.Trimesh:
    """Read a mesh file and return it in metres.

    units: the file's length unit (m, cm, mm, in); scale: a further factor (None: 1).
    Texture and normal seams are merged so a closed model comes out watertight; a closed
    model whose faces are wound inwards (negative volume) is turned outward. Raises
    MeshError naming the file when it is missing, of another format, unreadable, empty,
    has non-finite vertices, or fails validate_mesh (watertight / graspable if required;
    larger than 1 m, which usually means wrong units).
    """
    path = Path(path)
    if units not in UNITS:
        raise MeshError(str(path), f"unknown units {units!r}; use one of {sorted(UNITS)}")
    if path.suffix.lower() not in FORMATS:
        raise MeshError(str(path), f"unsupported format {path.suffix!r}; use {', '.join(FORMATS)}")
    if not path.is_file():
        raise MeshError(str(path), "no such file")
    if path.stat().st_size == 0:
        raise MeshError(str(path), "the file is empty")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # trimesh raises many kinds for unreadable files
        reason = f"cannot be read as a mesh ({type(error).__name__}: {error})"
        raise MeshError(str(path), reason) from error
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(str(path), "the mesh is empty (no faces could be read)")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    raw = trimesh.Trimesh(vertices, loaded.faces, process=False)
    validate_mesh(
        raw, str(path), require_watertight=False, require_graspable=False, max_extent=None
    )
    mesh = trimesh.Trimesh(
        vertices * UNITS[units] * (1.0 if scale is None else scale), loaded.faces
    )
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()  # faces wound inwards (normals pointing in): the same solid, outward
    validate_mesh(
        mesh, str(path), require_watertight=require_watertight, require_graspable=require_graspable
    )
    return mesh
