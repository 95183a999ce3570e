"""The GPNet gripper, the grasp trial in both modes, parallel runs and the bench helpers.

Objects are boxes made here (trimesh.creation.box resting on z = 0); grasp poses are built
from rotation matrices: identity = top-down, closing along world x, palm above.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
import trimesh

from l2g.data.objects.urdf import GPNET_DENSITY, write_convex_parts_obj, write_object_urdf
from l2g.data.sim import (
    COLLISION_GROUND,
    COLLISION_OBJECT,
    OUTCOME_NAMES,
    SUCCESS,
    UNTOUCHED,
)
from l2g.data.sim.bench import agreement, bench_sim, stratified_sample
from l2g.data.sim.gripper import (
    FINGER_TRAVEL,
    MAX_OPENING,
    gripper_urdf_path,
    gripper_urdf_text,
    hand_joint_targets,
    length_to_joint,
)
from l2g.data.sim.parallel import simulate_objects
from l2g.data.sim.trial import FINGERS, GraspSimulator

TOP_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # wxyz: gripper frame = world frame


def quat(rotation: np.ndarray) -> np.ndarray:
    """(3,3) rotation -> (4,) wxyz."""
    m = np.eye(4)
    m[:3, :3] = rotation
    return trimesh.transformations.quaternion_from_matrix(m)


def make_box(folder, name: str, size: float) -> str:
    box = trimesh.creation.box(extents=[size] * 3)
    box.apply_translation([0, 0, size / 2])
    write_convex_parts_obj(folder / f"{name}.obj", [box])
    write_object_urdf(
        folder / f"{name}.urdf",
        name,
        f"{name}.obj",
        f"{name}.obj",
        box.volume * GPNET_DENSITY,
        [0, 0, size / 2],
    )
    return str(folder / f"{name}.urdf")


@pytest.fixture(scope="module")
def boxes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("objects")
    return {"box5": make_box(folder, "box5", 0.05), "box10": make_box(folder, "box10", 0.10)}


@pytest.fixture(scope="module")
def sims(boxes):
    made = {
        (name, mode): GraspSimulator(path, mode)
        for name, path in boxes.items()
        for mode in ("fast", "faithful")
    }
    yield made
    for sim in made.values():
        sim.close()


# Hand-checked cases: (object, centre, expected). Box5 spans |x|, |y| <= 25 mm, z in [0, 50];
# the open fingers span |x| in [42.5, 72.5] mm, z = centre + 15 +- 24 mm; the palm starts
# 24.1 mm above the gripper frame.
CASES = {
    "centred antipodal grasp": ("box5", [0.0, 0.0, 0.025], SUCCESS),
    "fingers below the table": ("box5", [0.0, 0.0, 0.0], COLLISION_GROUND),
    "a finger inside the box": ("box5", [0.045, 0.0, 0.025], COLLISION_OBJECT),
    "20 cm away from the box": ("box5", [0.20, 0.0, 0.025], UNTOUCHED),
    "10 cm box, 85 mm opening": ("box10", [0.0, 0.0, 0.05], COLLISION_OBJECT),
}


@pytest.mark.parametrize("mode", ["fast", "faithful"])
@pytest.mark.parametrize("case", list(CASES))
def test_hand_checked_trials(sims, mode, case):
    name, centre, expected = CASES[case]
    outcome = sims[name, mode].run(np.array([centre]), TOP_DOWN[None])
    assert outcome.dtype == np.int8
    assert OUTCOME_NAMES[outcome[0]] == OUTCOME_NAMES[expected]


def test_rotated_grasp_succeeds(sims):
    """Closing along world y (yaw 90 degrees) and along a tilted axis also grasp the box."""
    yaw = quat(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])[:3, :3])
    tilt = quat(trimesh.transformations.rotation_matrix(0.3, [1, 0, 0])[:3, :3])
    centres = np.array([[0.0, 0.0, 0.025], [0.0, 0.0, 0.03]])
    for mode in ("fast", "faithful"):
        outcomes = sims["box5", mode].run(centres, np.stack([yaw, tilt]))
        assert list(outcomes) == [SUCCESS, SUCCESS], mode


def random_grasps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Top-down-ish grasps around box5: a mix of successes, collisions and misses."""
    rng = np.random.default_rng(seed)
    centres = np.c_[rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(-0.005, 0.06, n)]
    axes = rng.normal(size=(n, 3))
    angles = rng.uniform(-0.6, 0.6, n)
    quats = np.array(
        [
            quat(trimesh.transformations.rotation_matrix(a, v)[:3, :3])
            for a, v in zip(angles, axes, strict=True)
        ]
    )
    return centres, quats


@pytest.mark.parametrize("mode", ["fast", "faithful"])
def test_trials_are_independent_of_order(sims, boxes, mode):
    n = 24 if mode == "fast" else 8
    centres, quats = random_grasps(n, seed=1)
    sim = sims["box5", mode]
    first = sim.run(centres, quats)
    order = np.random.default_rng(2).permutation(n)
    again = np.empty_like(first)
    again[order] = sim.run(centres[order], quats[order])
    np.testing.assert_array_equal(first, again)
    assert len(set(first.tolist())) >= 3  # the mix exercises several outcomes
    with GraspSimulator(boxes["box5"], mode) as fresh:
        np.testing.assert_array_equal(fresh.run(centres[-3:], quats[-3:]), first[-3:])


def test_restore_leaves_no_trace(sims):
    """The object's final pose after a trial is bit-identical whatever ran before."""
    sim = sims["box5", "fast"]
    centres, quats = random_grasps(6, seed=3)
    grasp = (np.array([[0.004, -0.002, 0.03]]), TOP_DOWN[None])

    def final_pose() -> tuple:
        assert sim.run(*grasp)[0] == SUCCESS
        return pb.getBasePositionAndOrientation(sim.object, physicsClientId=sim.client)

    before = final_pose()
    sim.run(centres, quats)
    assert final_pose() == before


def test_fast_matches_faithful_on_a_mix(sims):
    centres, quats = random_grasps(12, seed=4)
    np.testing.assert_array_equal(
        sims["box5", "fast"].run(centres, quats), sims["box5", "faithful"].run(centres, quats)
    )


def test_parallel_equals_serial(boxes):
    c5, q5 = random_grasps(20, seed=5)
    c10, q10 = random_grasps(7, seed=6)
    jobs = [(boxes["box5"], c5, q5), (boxes["box10"], c10, q10)]
    serial = simulate_objects(jobs, workers=1, mode="fast")
    parallel = simulate_objects(jobs, workers=2, mode="fast", chunk_size=6)
    assert [len(r) for r in parallel] == [20, 7]
    for s, p in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(s, p)
    with GraspSimulator(boxes["box5"], "fast") as sim:
        np.testing.assert_array_equal(sim.run(c5, q5), serial[0])


def test_gripper_geometry():
    """Open inner faces at x = +-42.5 mm, palm z in [24.1, 114.1] mm, 85 to 2 mm openings."""
    cid = pb.connect(pb.DIRECT)
    try:
        g = pb.loadURDF(str(gripper_urdf_path()), useFixedBase=True, physicsClientId=cid)
        palm = np.array(pb.getAABB(g, 5, physicsClientId=cid))
        left, right = (np.array(pb.getAABB(g, link, physicsClientId=cid)) for link in FINGERS)
        margin = 2e-3  # AABBs carry pybullet's collision margin
        assert np.allclose(palm[:, 2], [0.0241, 0.1141], atol=margin)
        assert np.allclose([left[0, 0], right[1, 0]], [0.0425, -0.0425], atol=margin)
        assert left[0, 0] - right[1, 0] == pytest.approx(MAX_OPENING, abs=2 * margin)
        for link in FINGERS:
            info = pb.getJointInfo(g, link, physicsClientId=cid)
            assert (info[8], info[9], info[10], info[11]) == (0.0, FINGER_TRAVEL, 1000.0, 3.0)
            pb.resetJointState(g, link, FINGER_TRAVEL, physicsClientId=cid)
        left, right = (np.array(pb.getAABB(g, link, physicsClientId=cid)) for link in FINGERS)
        assert left[0, 0] - right[1, 0] == pytest.approx(0.002, abs=2 * margin)
        assert [pb.getJointInfo(g, j, physicsClientId=cid)[10:12] for j in range(6)] == [
            (1000.0, 0.2)
        ] * 6
    finally:
        pb.disconnect(cid)
    assert "gpnet_parallel_simple" in gripper_urdf_text()
    assert length_to_joint(0.084) == pytest.approx(-0.0005)


def test_hand_joint_targets_reproduce_the_pose():
    rng = np.random.default_rng(7)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[0] = [0, np.sqrt(0.5), 0, np.sqrt(0.5)]  # closing axis vertical: pitch = -90 degrees
    positions = rng.normal(size=(50, 3))
    targets = hand_joint_targets(positions, q)
    cid = pb.connect(pb.DIRECT)
    try:
        g = pb.loadURDF(str(gripper_urdf_path()), useFixedBase=True, physicsClientId=cid)
        for t, p, quat_xyzw in zip(targets, positions, q, strict=True):
            for j in range(6):
                pb.resetJointState(g, j, t[j], physicsClientId=cid)
            frame = pb.getLinkState(g, 5, computeForwardKinematics=True, physicsClientId=cid)
            np.testing.assert_allclose(frame[4], p, atol=1e-6)
            got = np.array(pb.getMatrixFromQuaternion(frame[5])).reshape(3, 3)
            want = np.array(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
            np.testing.assert_allclose(got, want, atol=1e-6)
    finally:
        pb.disconnect(cid)


def test_stratified_sample():
    classes = np.array([0] * 50 + [1] * 5 + [2] * 500)
    s = stratified_sample(classes, 60, seed=0)
    assert len(s) == 60 and len(np.unique(s)) == 60
    assert np.bincount(classes[s]).tolist() == [28, 5, 27]  # 20 each; class 1 is short
    np.testing.assert_array_equal(s, stratified_sample(classes, 60, seed=0))
    assert len(stratified_sample(classes, 10_000, seed=0)) == len(classes)


def test_bench_and_agreement_smoke(boxes):
    centres, quats = random_grasps(10, seed=8)
    jobs = [(boxes["box5"], centres, quats)]
    report = bench_sim(jobs, workers=1)
    assert report["trials"] == 10 and report["agrees_with_serial"]
    assert report["trials_per_s_per_core"] > 0
    result = agreement(jobs, sample_size=6, seed=0)
    assert result["sample"] == 6
    assert np.sum(result["confusion"]) == 6
    assert 0.0 <= result["agreement"] <= 1.0
