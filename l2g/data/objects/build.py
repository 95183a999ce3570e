"""Writing an object's files, and shape distances for reporting test-set novelty.

Layout under a set folder (DESIGN.md): meshes/<id>.obj (visual / ray-cast mesh),
collision/<id>.obj (one `o` block per convex part), urdf/<id>.urdf (mesh paths relative
to the URDF: ../meshes/<id>.obj, ../collision/<id>.obj). Every file is written through a
temporary file and renamed; the URDF comes last, so a URDF means a complete object.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from l2g.data.objects.checks import graspable_width
from l2g.data.objects.collision import (
    MAX_HAUSDORFF,
    hausdorff_distance,
    sample_surface,
    union_mesh,
)
from l2g.data.objects.urdf import GPNET_DENSITY, write_convex_parts_obj, write_object_urdf
from l2g.io import atomic_path

CHAMFER_SAMPLES = 1024


def write_object(
    set_dir: str | Path,
    obj_id: str,
    mesh: trimesh.Trimesh,
    parts: Sequence[trimesh.Trimesh],
    density: float = GPNET_DENSITY,
    hausdorff: float | None = None,
) -> dict:
    """Write the visual mesh, the collision parts and the URDF of one object.

    mass = volume * density (kg/m^3; the default is the authors' 2 kg/m^3), the volume
    and centre of mass those of the watertight mesh, or of the parts' union when the
    mesh is not watertight. hausdorff (m) is measured (hausdorff_distance, seed 0) when
    not given. Returns the manifest fields of the object.
    """
    set_dir = Path(set_dir)
    solid = mesh if mesh.is_watertight and mesh.volume > 0 else union_mesh(parts)
    volume, centre = float(solid.volume), np.asarray(solid.center_mass, dtype=np.float64)
    if hausdorff is None:
        hausdorff = hausdorff_distance(mesh, parts, rng=np.random.default_rng(0))
    files = {
        "mesh": f"meshes/{obj_id}.obj",
        "collision": f"collision/{obj_id}.obj",
        "urdf": f"urdf/{obj_id}.urdf",
    }
    with atomic_path(set_dir / files["mesh"]) as tmp:
        mesh.export(tmp, file_type="obj", include_normals=False, include_texture=False)
    write_convex_parts_obj(set_dir / files["collision"], parts)
    write_object_urdf(
        set_dir / files["urdf"],
        obj_id,
        visual_mesh=f"../{files['mesh']}",
        collision_mesh=f"../{files['collision']}",
        mass=volume * density,
        centre_of_mass=centre,
    )
    return {
        "id": obj_id,
        "extents": [float(e) for e in mesh.extents],
        "volume": volume,
        "mass": volume * density,
        "density": float(density),
        "centre_of_mass": [float(c) for c in centre],
        "n_parts": len(parts),
        "hausdorff_mm": float(hausdorff) * 1000.0,
        "hausdorff_ok": bool(hausdorff <= MAX_HAUSDORFF),
        "watertight": bool(mesh.is_watertight),
        "graspable": graspable_width(mesh),
        "files": files,
    }


def chamfer_distance(
    mesh_a: trimesh.Trimesh,
    mesh_b: trimesh.Trimesh,
    n_samples: int = CHAMFER_SAMPLES,
    rng: np.random.Generator | None = None,
) -> float:
    """Symmetric Chamfer distance (m): the mean over both directions of the distance from
    a surface sample of one mesh to the nearest surface sample of the other, in the
    meshes' own frames (the dataset frame: centred, bottom at z = 0)."""
    rng = np.random.default_rng(0) if rng is None else rng
    a, b = sample_surface(mesh_a, n_samples, rng), sample_surface(mesh_b, n_samples, rng)
    return _chamfer(a, cKDTree(a), b, cKDTree(b))


def nearest_training_distance(
    test_meshes: Sequence[trimesh.Trimesh],
    train_meshes: Sequence[trimesh.Trimesh],
    n_samples: int = CHAMFER_SAMPLES,
    seed: int = 0,
) -> list[float]:
    """For each test mesh, the Chamfer distance (m) to its nearest training mesh.

    Meshes are compared in the dataset frame (centred at x, y = 0, bottom at z = 0), with
    no search over rotations about z: for shapes that are not symmetric about the
    vertical this is an upper bound of the distance up to yaw.
    """
    rng = np.random.default_rng(seed)
    train = [sample_surface(m, n_samples, rng) for m in train_meshes]
    train_trees = [cKDTree(t) for t in train]
    out = []
    for mesh in test_meshes:
        points = sample_surface(mesh, n_samples, rng)
        tree = cKDTree(points)
        out.append(
            min(_chamfer(points, tree, t, tt) for t, tt in zip(train, train_trees, strict=True))
        )
    return out


def _chamfer(a: np.ndarray, tree_a: cKDTree, b: np.ndarray, tree_b: cKDTree) -> float:
    return float(0.5 * (tree_b.query(a)[0].mean() + tree_a.query(b)[0].mean()))
