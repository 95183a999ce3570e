"""Objects: procedural categories, collision parts, checks, external set, resting poses,
user meshes and the written files."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest
import trimesh

from l2g.data.objects.build import chamfer_distance, nearest_training_distance, write_object
from l2g.data.objects.checks import MeshError, graspable_width, validate_mesh
from l2g.data.objects.collision import (
    convex_decomposition,
    convex_hull_parts,
    hausdorff_distance,
    points_inside_parts,
)
from l2g.data.objects.external import EXTERNAL_SIZE, HOUSEHOLD, list_external_sources, load_external
from l2g.data.objects.importer import load_user_mesh
from l2g.data.objects.procedural import (
    CATEGORIES,
    HELD_OUT,
    RANGES,
    generate,
    generate_from_spec,
    make_procedural_specs,
)
from l2g.data.objects.resting import place_resting, resting_poses
from l2g.data.objects.urdf import read_convex_parts_obj

SEEDS = (0, 1, 2)
SPLITS = ("train", "val", "test")


@pytest.fixture(scope="module")
def objects() -> dict:
    """(category, split, seed) -> ProceduralObject, generated once for the module."""
    return {
        (c, split, seed): generate(c, np.random.default_rng(seed), split)
        for c in CATEGORIES
        for split in SPLITS
        for seed in SEEDS
    }


def test_every_category_is_watertight_sized_and_resting(objects):
    for (category, split, seed), obj in objects.items():
        name = f"{category}/{split}/{seed}"
        mesh = obj.mesh
        assert obj.category == category
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, name
        lo, hi = mesh.bounds
        assert abs(lo[2]) < 1e-9, name
        assert np.allclose((lo[:2] + hi[:2]) / 2.0, 0.0, atol=1e-9), name
        assert mesh.extents.min() > 0.060 and mesh.extents.max() < 0.150, (name, mesh.extents)


def test_train_and_test_draw_from_their_ranges(objects):
    for (category, split, seed), obj in objects.items():
        name, (lo, hi) = HELD_OUT[category]
        value = obj.params[name]
        assert obj.params["held_out"] == name
        r_lo, r_hi = RANGES[category][name]
        assert r_lo <= value <= r_hi
        if split == "test":
            assert lo <= value <= hi, (category, split, seed, value)
        else:
            assert not lo < value < hi, (category, split, seed, value)


def test_objects_vary_within_a_category(objects):
    for category in CATEGORIES:
        params = [objects[(category, "train", seed)].params for seed in SEEDS]
        numeric = [k for k, v in params[0].items() if isinstance(v, float)]
        assert len(numeric) >= 3
        for k in numeric:
            assert len({round(p[k], 9) for p in params}) == len(SEEDS), (category, k)
        extents = {tuple(np.round(objects[(category, "train", s)].mesh.extents, 6)) for s in SEEDS}
        assert len(extents) == len(SEEDS), category


def test_same_seed_same_object():
    for category in ("mug", "tissue_box", "toy_car"):
        a = generate(category, np.random.default_rng(7), "test")
        b = generate(category, np.random.default_rng(7), "test")
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
        assert np.array_equal(a.mesh.faces, b.mesh.faces)
        assert len(a.parts) == len(b.parts)
        assert all(
            np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, b.parts, strict=True)
        )
        assert a.params == b.params


def test_parts_are_convex_and_close_to_the_mesh(objects):
    for (category, _, _), obj in objects.items():
        assert obj.parts and all(p.is_convex and p.volume > 0 for p in obj.parts), category
    for category in CATEGORIES:
        obj = objects[(category, "test", 1)]
        distance = hausdorff_distance(obj.mesh, obj.parts, 2000, np.random.default_rng(0))
        assert distance < 0.002, (category, distance)


def _axis_points(z0: float, z1: float, x: float = 0.0) -> np.ndarray:
    z = np.linspace(z0, z1, 12)
    return np.column_stack([np.full_like(z, x), np.zeros_like(z), z])


def test_cavities_stay_open(objects):
    mug = objects[("mug", "train", 0)]
    axis_x = mug.mesh.bounds[0, 0] + mug.params["rim_diameter"] / 2.0
    inside = _axis_points(mug.params["bottom"] + 0.004, mug.params["height"] - 0.002, axis_x)
    bowl = objects[("bowl", "train", 0)]
    bowl_inside = _axis_points(bowl.params["wall"] + 0.003, bowl.params["height"] - 0.002)
    box = objects[("tissue_box", "train", 0)]
    h, d = box.params["height"], box.params["slot_depth"]
    box_inside = _axis_points(h - d + 0.001, h - 0.0005)  # the recess, up through the slot
    for obj, points in ((mug, inside), (bowl, bowl_inside), (box, box_inside)):
        assert not points_inside_parts(points, obj.parts).any(), obj.category
        assert not obj.mesh.contains(points).any(), obj.category
    # Looking down into the cup, the ray reaches the cup's floor (not the rim).
    hit, _, _ = mug.mesh.ray.intersects_location([[axis_x, 0, 0.2]], [[0, 0, -1]])
    assert hit[:, 2].max() == pytest.approx(mug.params["bottom"], abs=1e-4)


def test_specs_are_deterministic_and_independent():
    specs = make_procedural_specs({"train": 3, "val": 1, "test": 2}, seed=5)
    assert len(specs) == 6 * len(CATEGORIES)
    assert [s["id"] for s in specs[:6]] == [f"bowl-{i:03d}" for i in range(6)]
    assert [s["split"] for s in specs[:6]] == ["train"] * 3 + ["val"] + ["test"] * 2
    assert specs == make_procedural_specs({"train": 3, "val": 1, "test": 2}, seed=5)
    assert len({s["seed"] for s in specs}) == len(specs)
    fewer = make_procedural_specs({"train": 1, "val": 1, "test": 2}, seed=5)
    test_seeds = [s["seed"] for s in specs if s["split"] == "test"]
    assert test_seeds == [s["seed"] for s in fewer if s["split"] == "test"]
    other = make_procedural_specs({"train": 3, "val": 1, "test": 2}, seed=6)
    assert {s["seed"] for s in other}.isdisjoint({s["seed"] for s in specs})
    obj = generate_from_spec(next(s for s in specs if s["category"] == "cylinder"))
    assert obj.category == "cylinder"
    with pytest.raises(ValueError, match="splits"):
        make_procedural_specs({"training": 1}, seed=0)
    with pytest.raises(ValueError, match="category"):
        generate("chair", np.random.default_rng(0))


def test_nearly_every_object_is_graspable(objects):
    graspable = [graspable_width(obj.mesh) for obj in objects.values()]
    assert np.mean(graspable) >= 0.95
    ball = trimesh.creation.icosphere(3, radius=0.075)
    ball.apply_translation([0, 0, 0.075])
    assert not graspable_width(ball)  # chords near the top are short, but not antipodal


def test_validate_mesh_names_the_file_and_the_problem():
    box = trimesh.creation.box((0.07, 0.08, 0.09))
    box.apply_translation([0, 0, 0.045])
    validate_mesh(box, "box.obj", require_watertight=True)
    empty = trimesh.Trimesh()
    nan = box.copy()
    nan.vertices[3] = [np.nan, 0, 0]
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    big = trimesh.creation.box((0.3, 0.3, 0.3))
    big.apply_translation([0, 0, 0.15])
    cases = [
        (empty, "empty"),
        (nan, "not finite"),
        (open_box, "not watertight"),
        (big, "too big"),
    ]
    for mesh, reason in cases:
        with pytest.raises(MeshError, match=reason) as error:
            validate_mesh(mesh, "models/thing.obj", require_watertight=True)
        assert "models/thing.obj" in str(error.value)
        assert error.value.source == "models/thing.obj"
    validate_mesh(open_box, "open.obj", require_watertight=False)
    validate_mesh(big, "big.obj", require_watertight=True, require_graspable=False)


def test_external_sources_load_scale_and_rest():
    sources = list_external_sources(16, seed=0)
    assert [s["name"] for s in sources[: len(HOUSEHOLD)]] == [h["name"] for h in HOUSEHOLD]
    assert all(s["kind"] == "random_urdf" for s in sources[len(HOUSEHOLD) :])
    assert sources == list_external_sources(16, seed=0)
    assert len({s["id"] for s in sources}) == 16
    quick = [s for s in sources if s["coacd"] is None][:2] + sources[-2:]
    for source in quick:
        mesh, parts = load_external(source, np.random.default_rng(source["seed"]))
        assert mesh.is_watertight, source["id"]
        assert EXTERNAL_SIZE[0] <= mesh.extents.max() <= EXTERNAL_SIZE[1], source["id"]
        assert all(p.is_convex for p in parts)
        assert hausdorff_distance(mesh, parts, 1000, np.random.default_rng(0)) < 0.002
        poses = resting_poses(mesh, parts, n_drops=8, rng=np.random.default_rng(0))
        assert poses and 0.0 < sum(f for _, f in poses) <= 1.0 + 1e-9
        rotation, _ = poses[0]
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9)
        placed, moved = place_resting(mesh, parts, rotation)
        lo, hi = placed.bounds
        assert abs(lo[2]) < 1e-9 and np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        assert len(moved) == len(parts)


def test_resting_poses_of_a_box_are_its_faces():
    box = trimesh.creation.box((0.04, 0.07, 0.12))
    tilt = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))
    box.apply_transform(tilt)
    poses = resting_poses(box, [box], n_drops=12, rng=np.random.default_rng(1))
    assert 1 <= len(poses) <= 3
    assert [f for _, f in poses] == sorted((f for _, f in poses), reverse=True)
    heights = set()
    for rotation, _ in poses:
        placed, _ = place_resting(box, [box], rotation)
        assert sorted(np.round(placed.extents, 4)) == [0.04, 0.07, 0.12]
        heights.add(round(placed.extents[2], 4))
    assert len(heights) == len(poses)  # distinct poses, not the same face twice
    assert 0.04 in heights  # lying on its largest face is the most likely rest


def test_importer_reads_obj_stl_ply(tmp_path):
    box = trimesh.creation.box((80.0, 60.0, 70.0))  # millimetres
    for suffix in (".obj", ".stl", ".ply"):
        path = tmp_path / f"box{suffix}"
        box.export(path)
        mesh = load_user_mesh(path, scale=None, units="mm")
        assert mesh.is_watertight, suffix
        assert np.allclose(sorted(mesh.extents), [0.06, 0.07, 0.08]), suffix
    doubled = load_user_mesh(tmp_path / "box.stl", scale=2.0, units="mm")
    assert np.allclose(sorted(doubled.extents), [0.12, 0.14, 0.16])
    with pytest.raises(MeshError, match="not in metres"):
        load_user_mesh(tmp_path / "box.obj")  # millimetres read as metres


def test_importer_errors_name_the_file(tmp_path):
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nthis is not a mesh \x00\x01\x02")
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    no_faces = tmp_path / "points.obj"
    no_faces.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    nan = tmp_path / "nan.obj"
    nan.write_text(
        "v 0 0 0\nv 0.05 0 0\nv 0 nan 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    )
    cases = [
        (garbage, "cannot be read|empty"),
        (empty, "empty"),
        (no_faces, "empty"),
        (nan, "not finite"),
        (tmp_path / "missing.stl", "no such file"),
        (tmp_path / "model.step", "unsupported format"),
    ]
    for path, reason in cases:
        with pytest.raises(MeshError, match=reason) as error:
            load_user_mesh(path, scale=None)
        assert str(path) in str(error.value)


def test_write_object_files_load_in_pybullet(tmp_path, objects):
    obj = objects[("mug", "train", 1)]
    entry = write_object(tmp_path, "mug-001", obj.mesh, obj.parts, density=2.0)
    for key in ("mesh", "collision", "urdf"):
        assert (tmp_path / entry["files"][key]).is_file()
    assert not list(tmp_path.rglob(".*"))  # no temporary files left behind
    assert (
        entry["n_parts"]
        == len(obj.parts)
        == len(read_convex_parts_obj(tmp_path / entry["files"]["collision"]))
    )
    assert entry["mass"] == pytest.approx(obj.mesh.volume * 2.0)
    assert entry["watertight"] and entry["hausdorff_ok"] and entry["graspable"]
    assert entry["hausdorff_mm"] < 2.0
    urdf = (tmp_path / entry["files"]["urdf"]).read_text()
    assert 'filename="../meshes/mug-001.obj"' in urdf
    assert 'filename="../collision/mug-001.obj"' in urdf
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(tmp_path / entry["files"]["urdf"]), physicsClientId=client)
        assert body >= 0
        assert pybullet.getDynamicsInfo(body, -1, physicsClientId=client)[0] == pytest.approx(
            entry["mass"], rel=1e-5
        )
        shapes = pybullet.getCollisionShapeData(body, -1, physicsClientId=client)
        assert len(shapes) >= 1
    finally:
        pybullet.disconnect(client)
    visual = trimesh.load(tmp_path / entry["files"]["mesh"], force="mesh")
    assert np.allclose(visual.bounds, obj.mesh.bounds, atol=1e-6)


def test_chamfer_and_nearest_training_distance(objects):
    a = objects[("cuboid", "train", 0)].mesh
    near = a.copy()
    near.apply_translation([0.002, 0, 0])
    far = objects[("bottle", "train", 0)].mesh
    rng = np.random.default_rng(0)
    assert chamfer_distance(a, a, 2000, rng) < chamfer_distance(a, near, 2000, rng)
    assert chamfer_distance(a, near, 2000, rng) < chamfer_distance(a, far, 2000, rng)
    d = nearest_training_distance([near, far], [a, objects[("bowl", "train", 0)].mesh])
    assert len(d) == 2 and d[0] < d[1]


def test_coacd_and_hull_parts():
    ring = trimesh.creation.annulus(r_min=0.02, r_max=0.035, height=0.03, sections=24)
    hull = convex_hull_parts(ring)
    assert len(hull) == 1
    parts = convex_decomposition(ring, threshold=0.05, max_parts=16, seed=0)
    assert 2 <= len(parts) <= 16 and all(p.is_convex for p in parts)
    assert not points_inside_parts([[0.0, 0.0, 0.0]], parts).any()  # the hole stays open
    assert points_inside_parts([[0.0, 0.0, 0.0]], hull).all()


def test_union_keeps_separate_solids_and_merges_touching_ones():
    from l2g.data.objects.collision import UNION_GAP, union_mesh

    a = trimesh.creation.box((0.02, 0.02, 0.02))
    apart, touching = a.copy(), a.copy()
    apart.apply_translation((0.1, 0.0, 0.0))
    touching.apply_translation((0.015, 0.0, 0.0))
    two = union_mesh([a, apart])  # two solids: both kept, in one watertight mesh
    assert two.body_count == 2 and two.is_watertight
    assert two.volume == pytest.approx(2 * (0.02 + 2 * UNION_GAP) ** 3, rel=0.05)
    one = union_mesh([a, touching])
    assert one.body_count == 1 and one.volume < two.volume
