"""The external unseen set: meshes nobody here wrote, from pybullet_data.

Two kinds of source:
- household objects (HOUSEHOLD: duck, teddy, lego brick, bunny, soccer ball, torus,
  shape sorter, tray, toy cylinder and prism, domino, sphere). Where the file is a set of
  convex pieces (VHACD output: teddy, lego), the pieces are the collision parts and their
  union is the visual mesh; otherwise the watertight visual mesh is decomposed (one hull
  when nearly convex, else CoACD with the threshold measured to stay near 2 mm);
- random_urdfs blobs (1000, each OBJ a few convex pieces): the pieces are the collision
  parts, their manifold3d union (pieces grown by 0.05 mm so touching ones join) the
  watertight visual mesh. Only blobs whose union is one connected body are listed.
Each object is scaled so its largest side is uniform in EXTERNAL_SIZE (drawn per object,
ShapeNetSem-like) and is not forced to be graspable. Resting poses come afterwards
(resting.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet_data
import trimesh

from l2g.data.objects.checks import MeshError, validate_mesh
from l2g.data.objects.collision import (
    convex_hull,
    convex_hull_parts,
    decompose_within,
    union_mesh,
)
from l2g.data.objects.urdf import read_convex_parts_obj

EXTERNAL_SIZE = (0.060, 0.150)  # m, largest side, uniform per object
N_RANDOM_URDFS = 1000

# name, visual mesh (None: the union of the parts), convex pieces (None: decompose),
# CoACD threshold (None: one hull, the object is nearly convex). Paths are relative to
# pybullet_data. The thresholds were measured (Hausdorff at a 100 mm size): duck 0.03
# (1.6 mm; its VHACD file is 7 mm off), bunny 0.02 (1.9 mm), torus, shape sorter and
# tray 0.04 (1.4-1.9 mm). pybullet's mug is left out: its handle is not closed.
HOUSEHOLD: tuple[dict, ...] = (
    {"name": "duck", "visual": "duck.obj", "pieces": None, "coacd": 0.03},
    {"name": "teddy", "visual": None, "pieces": "teddy2_VHACD_CHs.obj", "coacd": None},
    {"name": "lego", "visual": None, "pieces": "lego/lego_vhacd.obj", "coacd": None},
    {"name": "bunny", "visual": "bunny.obj", "pieces": None, "coacd": 0.02},
    {"name": "soccerball", "visual": "soccerball.obj", "pieces": None, "coacd": None},
    {"name": "torus", "visual": "torus/torus_textured.obj", "pieces": None, "coacd": 0.04},
    {"name": "shape_sorter", "visual": "toys/shape_sorter.obj", "pieces": None, "coacd": 0.04},
    {"name": "tray", "visual": "toys/concave_box.obj", "pieces": None, "coacd": 0.04},
    {"name": "toy_cylinder", "visual": "toys/cylinder.obj", "pieces": None, "coacd": None},
    {"name": "toy_prism", "visual": "toys/prism.obj", "pieces": None, "coacd": None},
    {"name": "domino", "visual": "domino/domino.obj", "pieces": None, "coacd": None},
    {"name": "sphere", "visual": "sphere_smooth.obj", "pieces": None, "coacd": None},
)
COACD_MAX_PARTS = 96  # the bunny needs about that many to stay near 2 mm


def data_root() -> Path:
    return Path(pybullet_data.getDataPath())


def list_external_sources(n: int, seed: int) -> list[dict]:
    """n external sources: the household objects first (in HOUSEHOLD order), then
    random_urdfs blobs in an order drawn with `seed`, skipping blobs whose pieces do not
    form one connected body. Each source has an id, its files (relative to
    pybullet_data) and a seed of its own (for its scale) from SeedSequence((seed, i))."""
    sources = [{"id": f"ext-{h['name']}", "kind": "household", **h} for h in HOUSEHOLD[:n]]
    order = np.random.default_rng(seed).permutation(N_RANDOM_URDFS)
    for index in order:
        if len(sources) >= n:
            break
        pieces = f"random_urdfs/{index:03d}/{index:03d}.obj"
        if not _connected(_read_pieces(data_root() / pieces)):
            continue
        sources.append(
            {
                "id": f"ext-blob-{index:03d}",
                "kind": "random_urdf",
                "name": f"blob{index:03d}",
                "visual": None,
                "pieces": pieces,
                "coacd": None,
            }
        )
    for i, source in enumerate(sources):
        source["seed"] = int(np.random.SeedSequence((seed, i)).generate_state(1)[0])
    return sources


def load_external(
    source: dict, rng: np.random.Generator
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """Visual mesh and convex collision parts of one source, in metres: scaled so the
    largest side is uniform in EXTERNAL_SIZE (drawn with rng), centred at x, y = 0 with
    the bottom at z = 0 (not yet in a resting pose)."""
    root = data_root()
    target = rng.uniform(*EXTERNAL_SIZE)
    pieces = _read_pieces(root / source["pieces"]) if source["pieces"] else None
    visual = _read_mesh(root / source["visual"]) if source["visual"] else None
    points = visual.vertices if visual is not None else np.vstack([p.vertices for p in pieces])
    lo, hi = points.min(axis=0), points.max(axis=0)
    scale = target / float((hi - lo).max())
    shift = -np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    parts = None if pieces is None else [convex_hull((p.vertices + shift) * scale) for p in pieces]
    if visual is None:
        mesh = union_mesh(parts)
    else:
        mesh = trimesh.Trimesh((visual.vertices + shift) * scale, visual.faces, process=False)
    validate_mesh(mesh, source["id"], require_watertight=True, require_graspable=False)
    if parts is None and source["coacd"] is None:
        parts = convex_hull_parts(mesh)
    elif parts is None:
        parts, _ = decompose_within(
            mesh,
            thresholds=(source["coacd"], source["coacd"] * 0.7),
            max_parts=COACD_MAX_PARTS,
            seed=0,
        )
    return mesh, parts


def _connected(pieces: list[trimesh.Trimesh]) -> bool:
    """Whether the pieces, scaled to a 100 mm object, form one body (union_mesh's gap)."""
    points = np.vstack([p.vertices for p in pieces])
    scale = 0.1 / float(np.ptp(points, axis=0).max())
    return union_mesh([convex_hull(p.vertices * scale) for p in pieces]).body_count == 1


def _read_pieces(path: Path) -> list[trimesh.Trimesh]:
    """The convex pieces of an OBJ, one hull per `o` block (as pybullet builds them)."""
    return [convex_hull(v) for v in read_convex_parts_obj(path) if len(v) >= 4]


def _read_mesh(path: Path) -> trimesh.Trimesh:
    """A visual mesh with texture and normal seams merged (so it can be watertight)."""
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # trimesh raises many kinds for unreadable files
        raise MeshError(str(path), f"cannot be read as a mesh ({error})") from error
    mesh = trimesh.Trimesh(loaded.vertices, loaded.faces, process=True)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh
