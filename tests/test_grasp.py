"""Tests for l2g.grasp: hand-checked frames, the tie-break, quaternions, angles, round trips."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from l2g import grasp as g

RNG_SEED = 0

# Horizontal pair along world x at 5 cm height, c1 at +x (so X = +x already canonical).
PAIR_X = np.array([[0.03, 0.0, 0.05], [-0.03, 0.0, 0.05]])

# By hand: X = (1, 0, 0) has X_x * X_y = 0 <= 1e-6, so X' = (1.001, 0.001, 0.001) / n;
# tY = z x X' = (-X'_y, X'_x, 0) / |.|; tZ = X' x tY.
_N = np.sqrt(1.001**2 + 2 * 0.001**2)
X_HAND = np.array([1.001, 0.001, 0.001]) / _N
TY_HAND = np.array([-0.001, 1.001, 0.0]) / np.sqrt(1.001**2 + 0.001**2)
TZ_HAND = np.cross(X_HAND, TY_HAND)


def random_contacts(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2, 3) generic contact pairs around an object at the origin, widths 1-85 mm."""
    centres = rng.uniform([-0.05, -0.05, 0.02], [0.05, 0.05, 0.15], size=(n, 3))
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    half = 0.5 * rng.uniform(0.001, g.MAX_WIDTH, size=(n, 1)) * axes
    return np.stack([centres + half, centres - half], axis=1)


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def assert_rotations(r: np.ndarray) -> None:
    eye = np.broadcast_to(np.eye(3), r.shape)
    np.testing.assert_allclose(np.swapaxes(r, -1, -2) @ r, eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


# --- grasp_frame: hand-checked cases -------------------------------------------------------


def test_horizontal_pair_frames_by_hand():
    contacts = np.stack([PAIR_X] * 3)
    r = g.grasp_frame(contacts, np.array([1.0, 0.0, -1.0]))
    assert_rotations(r)
    np.testing.assert_allclose(r[:, :, 0], np.stack([X_HAND] * 3), atol=1e-15)
    # cos = 1: Z = tY, horizontal, about world +y.
    np.testing.assert_allclose(r[0, :, 2], TY_HAND, atol=1e-15)
    assert r[0, 2, 2] == 0.0
    np.testing.assert_allclose(r[0, :, 2], [0, 1, 0], atol=2e-3)
    # cos = 0: Z = tZ, straight up within the 1e-3 perturbation: a top-down grasp.
    np.testing.assert_allclose(r[1, :, 2], TZ_HAND, atol=1e-15)
    np.testing.assert_allclose(r[1, :, 2], [0, 0, 1], atol=2e-3)
    # cos = -1: Z = -tY.
    np.testing.assert_allclose(r[2, :, 2], -TY_HAND, atol=1e-15)
    # Y = Z x X throughout.
    np.testing.assert_allclose(r[:, :, 1], np.cross(r[:, :, 2], r[:, :, 0]), atol=1e-15)


def test_generic_axis_is_not_perturbed_and_cos_is_pitch():
    contacts = np.array([[[0.02, 0.01, 0.07], [-0.01, -0.02, 0.05]]])
    cos = np.array([0.3])
    r = g.grasp_frame(contacts, cos)[0]
    x = (contacts[0, 0] - contacts[0, 1]) / np.linalg.norm(contacts[0, 0] - contacts[0, 1])
    np.testing.assert_allclose(r[:, 0], x, atol=1e-15)
    t_y = np.cross([0, 0, 1], x)
    t_y /= np.linalg.norm(t_y)
    assert r[:, 2] @ t_y == pytest.approx(0.3, abs=1e-14)
    assert r[2, 2] > 0


def test_cos_is_clipped():
    contacts = np.stack([PAIR_X] * 2)
    r = g.grasp_frame(contacts, np.array([1.5, -7.0]))
    np.testing.assert_allclose(r, g.grasp_frame(contacts, np.array([1.0, -1.0])))
    assert np.isfinite(r).all()


def test_frames_orthonormal_with_z_up_for_every_pitch():
    rng = np.random.default_rng(RNG_SEED)
    contacts = random_contacts(rng, 1000)
    cos = np.linspace(-1.0, 1.0, 1000)
    r = g.grasp_frame(contacts, cos)
    assert_rotations(r)
    assert (r[:, 2, 2] >= 0).all()
    assert (r[:, 2, 0] >= 0).all()  # canonical X points up (or is horizontal)


def test_vertical_and_zero_width_pairs_give_valid_frames():
    contacts = np.array(
        [
            [[0.0, 0.0, 0.02], [0.0, 0.0, 0.08]],  # vertical closing axis
            [[0.01, 0.02, 0.05], [0.01, 0.02, 0.05]],  # coincident contacts
        ]
    )
    r = g.grasp_frame(contacts, np.array([0.5, 0.5]))
    assert_rotations(r)
    np.testing.assert_allclose(r[1, :, 0], np.full(3, 1 / np.sqrt(3)), atol=1e-15)


# --- canonical order and the tie-break -----------------------------------------------------


def test_tilted_pair_gets_x_up_whatever_the_order():
    low, high = np.array([0.0, 0.0, 0.03]), np.array([0.02, 0.01, 0.06])
    both = np.array([[low, high], [high, low]])
    out = g.canonical_contacts(both)
    np.testing.assert_array_equal(out[0], [high, low])
    np.testing.assert_array_equal(out[1], [high, low])


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ([0.01, 0.02, 0.05], [-0.02, 0.01, 0.05]),  # horizontal, X_x > 0 decides
        ([-0.02, 0.01, 0.05], [0.01, 0.02, 0.05]),
        ([0.0, 0.03, 0.05], [0.0, -0.03, 0.05]),  # along y: X_x == 0, X_y > 0 decides
        ([0.0, -0.03, 0.05], [0.0, 0.03, 0.05]),
        ([0.03, 0.0, 0.05 + 1e-18], [-0.03, 0.0, 0.05]),  # X_z is rounding noise only
    ],
)
def test_horizontal_tie_break_is_order_independent(a, b):
    pairs = np.array([[a, b], [b, a]])
    out = g.canonical_contacts(pairs)
    np.testing.assert_array_equal(out[0], out[1])
    d = out[0, 0] - out[0, 1]
    assert d[0] > 0 or (d[0] == 0 and d[1] > 0)
    cos = np.array([0.4, 0.4])
    np.testing.assert_array_equal(g.grasp_frame(pairs, cos)[0], g.grasp_frame(pairs, cos)[1])
    centres, quats, widths = g.contacts_to_pose(pairs, cos)
    np.testing.assert_array_equal(centres[0], centres[1])
    np.testing.assert_array_equal(quats[0], quats[1])
    np.testing.assert_array_equal(widths[0], widths[1])


def test_order_independence_over_random_and_horizontal_pairs():
    rng = np.random.default_rng(RNG_SEED)
    contacts = random_contacts(rng, 500)
    contacts[:250, :, 2] = contacts[:250, :1, 2]  # half of them exactly horizontal
    cos = rng.uniform(-1, 1, 500)
    q_a = g.contacts_to_pose(contacts, cos)[1]
    q_b = g.contacts_to_pose(contacts[:, ::-1], cos)[1]
    np.testing.assert_array_equal(q_a, q_b)


def test_bad_shapes_are_reported():
    with pytest.raises(ValueError, match="contacts must have shape"):
        g.canonical_contacts(np.zeros((4, 3, 3)))
    with pytest.raises(ValueError, match="cos must have shape"):
        g.grasp_frame(np.zeros((4, 2, 3)), np.zeros(3))


# --- quaternions ---------------------------------------------------------------------------


def test_matrix_quaternion_round_trip_and_sign():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, 1000)
    # Half turns and near half turns exercise every branch of Shepperd's method.
    q[:4] = np.eye(4)
    q[4:7, 0] = 0.0
    q[7:10, 0] = 1e-9
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    r = g.quat_wxyz_to_matrix(q)
    back = g.matrix_to_quat_wxyz(r)
    assert (back[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(back, axis=-1), 1.0, atol=1e-15)
    canonical = np.where(q[:, :1] < 0, -q, q)
    np.testing.assert_allclose(back[10:], canonical[10:], atol=1e-12)
    np.testing.assert_allclose(g.quat_wxyz_to_matrix(back), r, atol=1e-12)  # half turns too
    scipy_q = g.quat_xyzw_to_wxyz(Rotation.from_matrix(r).as_quat())
    np.testing.assert_allclose(np.abs(np.sum(back * scipy_q, axis=-1)), 1.0, atol=1e-12)


def test_matrix_to_quat_keeps_leading_dims():
    r = np.broadcast_to(np.eye(3), (2, 5, 3, 3))
    q = g.matrix_to_quat_wxyz(r)
    assert q.shape == (2, 5, 4)
    np.testing.assert_array_equal(q[..., 0], 1.0)


def test_quaternion_order_conversions():
    q = np.array([[0.1, 0.2, 0.3, 0.4]])
    np.testing.assert_array_equal(g.quat_wxyz_to_xyzw(q), [[0.2, 0.3, 0.4, 0.1]])
    np.testing.assert_array_equal(g.quat_xyzw_to_wxyz(g.quat_wxyz_to_xyzw(q)), q)


def test_finger_swap_is_half_turn_about_own_z():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, 100)
    r = g.quat_wxyz_to_matrix(q)
    swapped = g.quat_wxyz_to_matrix(g.finger_swap(q))
    np.testing.assert_allclose(swapped, r @ np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    assert (g.finger_swap(q)[:, 0] >= 0).all()
    np.testing.assert_allclose(g.finger_swap([1.0, 0.0, 0.0, 0.0]), [0, 0, 0, 1])


def test_other_contact_order_is_the_finger_swapped_pose():
    # Negating X (the other contact order) is the finger-swapped grasp: same Z, X and Y negated.
    contacts = np.array([[[0.02, 0.01, 0.07], [-0.01, -0.02, 0.05]]])
    r = g.grasp_frame(contacts, np.array([0.2]))[0]
    q = g.matrix_to_quat_wxyz(r)
    swapped = g.quat_wxyz_to_matrix(g.finger_swap(q))
    np.testing.assert_allclose(swapped[:, 0], -r[:, 0], atol=1e-12)
    np.testing.assert_allclose(swapped[:, 2], r[:, 2], atol=1e-12)


# --- rotation_angle and centre_distance ---------------------------------------------------


def test_rotation_angle_cases():
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    about_z_90 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    q = random_quats(np.random.default_rng(RNG_SEED), 1)[0]
    assert g.rotation_angle(q, q) == pytest.approx(0.0, abs=1e-7)
    assert g.rotation_angle(q, -q) == pytest.approx(0.0, abs=1e-7)
    assert g.rotation_angle(ident, about_z_90) == pytest.approx(np.pi / 2, abs=1e-12)
    assert g.rotation_angle(ident, about_z_90, symmetric=False) == pytest.approx(np.pi / 2)
    assert g.rotation_angle(q, g.finger_swap(q)) == pytest.approx(0.0, abs=1e-7)
    assert g.rotation_angle(q, g.finger_swap(q), symmetric=False) == pytest.approx(np.pi)
    # 170 degrees about Z is 10 degrees from the finger-swapped grasp.
    about_z_170 = np.array([np.cos(np.radians(85)), 0.0, 0.0, np.sin(np.radians(85))])
    assert g.rotation_angle(ident, about_z_170) == pytest.approx(np.radians(10))
    assert g.rotation_angle(ident, about_z_170, symmetric=False) == pytest.approx(np.radians(170))
    # About X the finger swap does not help: 170 degrees stays 170.
    about_x_170 = np.array([np.cos(np.radians(85)), np.sin(np.radians(85)), 0.0, 0.0])
    assert g.rotation_angle(ident, about_x_170) == pytest.approx(np.radians(170))


def test_rotation_angle_matches_scipy_and_broadcasts_pairwise():
    rng = np.random.default_rng(RNG_SEED)
    q1, q2 = random_quats(rng, 30), random_quats(rng, 20)
    strict = g.rotation_angle(q1[:, None], q2[None, :], symmetric=False)
    sym = g.rotation_angle(q1[:, None], q2[None, :])
    assert strict.shape == sym.shape == (30, 20)
    r1 = Rotation.from_quat(g.quat_wxyz_to_xyzw(q1))
    r2 = Rotation.from_quat(g.quat_wxyz_to_xyzw(q2))
    expected = np.stack([(r1[i].inv() * r2).magnitude() for i in range(30)])
    np.testing.assert_allclose(strict, expected, atol=1e-7)
    assert (sym <= strict + 1e-12).all()
    np.testing.assert_allclose(sym[3, 4], g.rotation_angle(q1[3], q2[4]))


def test_centre_distance_broadcasts():
    a = np.array([[0.0, 0.0, 0.0], [0.03, 0.04, 0.0]])
    b = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.12], [0.03, 0.0, 0.0]])
    d = g.centre_distance(a[:, None], b[None, :])
    assert d.shape == (2, 3)
    np.testing.assert_allclose(d, [[0.0, 0.12, 0.03], [0.05, 0.13, 0.04]], atol=1e-15)
    assert g.centre_distance(a[1], a[1]) == 0.0


# --- poses, round trips, simulator pose ----------------------------------------------------


def test_contacts_to_pose_centre_width_and_axes():
    centres, quats, widths = g.contacts_to_pose(PAIR_X[None], np.array([0.0]))
    np.testing.assert_allclose(centres, [[0.0, 0.0, 0.05]])
    np.testing.assert_allclose(widths, [0.06])
    r = g.quat_wxyz_to_matrix(quats)[0]
    np.testing.assert_allclose(r[:, 0], X_HAND, atol=1e-12)
    np.testing.assert_allclose(r[:, 2], TZ_HAND, atol=1e-12)
    assert quats[0, 0] >= 0


def test_round_trip_contacts_pose_contacts_generic():
    rng = np.random.default_rng(RNG_SEED)
    contacts = g.canonical_contacts(random_contacts(rng, 1000))
    cos = rng.uniform(-1, 1, 1000)
    back, cos_back = g.pose_to_contacts(*g.contacts_to_pose(contacts, cos))
    np.testing.assert_allclose(back, contacts, atol=1e-12)
    np.testing.assert_allclose(cos_back, cos, atol=1e-9)


def test_round_trip_contacts_pose_contacts_axis_aligned():
    # The 0.001 guard tilts an axis-aligned X by ~1.4e-3 rad: contacts move <= width * 1e-3.
    rng = np.random.default_rng(RNG_SEED)
    n = 300
    centres = rng.uniform([-0.05, -0.05, 0.02], [0.05, 0.05, 0.15], size=(n, 3))
    axes = np.eye(3)[rng.integers(0, 3, n)] * rng.choice([-1.0, 1.0], size=(n, 1))
    widths = rng.uniform(0.001, g.MAX_WIDTH, n)
    half = 0.5 * widths[:, None] * axes
    contacts = g.canonical_contacts(np.stack([centres + half, centres - half], axis=1))
    cos = rng.uniform(-1, 1, n)
    back, cos_back = g.pose_to_contacts(*g.contacts_to_pose(contacts, cos))
    error = np.linalg.norm(back - contacts, axis=-1).max(axis=-1)
    assert (error <= 1e-3 * widths).all()
    np.testing.assert_allclose(cos_back, cos, atol=5e-3)
    horizontal = axes[:, 2] == 0  # only a vertical X is perturbed twice; the rest is exact
    np.testing.assert_allclose(cos_back[horizontal], cos[horizontal], atol=1e-9)


def test_round_trip_pose_contacts_pose():
    rng = np.random.default_rng(RNG_SEED)
    q = random_quats(rng, 1000)
    z_up = g.quat_wxyz_to_matrix(q)[:, 2, 2] >= 0
    q = q[z_up]  # poses approaching from below the table have no (c1, c2, cos) form
    q = np.where(q[:, :1] < 0, -q, q)
    n = len(q)
    centres = rng.uniform(-0.1, 0.1, size=(n, 3))
    widths = rng.uniform(0.001, g.MAX_WIDTH, n)
    contacts, cos = g.pose_to_contacts(centres, q, widths)
    centres_b, q_b, widths_b = g.contacts_to_pose(contacts, cos)
    np.testing.assert_allclose(centres_b, centres, atol=1e-15)
    np.testing.assert_allclose(widths_b, widths, atol=1e-15)
    np.testing.assert_allclose(g.rotation_angle(q_b, q), 0.0, atol=1e-6)
    # X_z < 0 poses come back finger-swapped; the others come back as they were.
    x_up = g.quat_wxyz_to_matrix(q)[:, 2, 0] > 0
    np.testing.assert_allclose(q_b[x_up], q[x_up], atol=1e-9)
    np.testing.assert_allclose(
        g.rotation_angle(q_b[~x_up], g.finger_swap(q[~x_up]), symmetric=False), 0.0, atol=1e-6
    )


def test_approach_cos_projects_z_onto_plane_orthogonal_to_x():
    rng = np.random.default_rng(RNG_SEED)
    contacts = random_contacts(rng, 200)
    cos = rng.uniform(-1, 1, 200)
    r = g.grasp_frame(contacts, cos)
    np.testing.assert_allclose(g.approach_cos(contacts, r[:, :, 2]), cos, atol=1e-12)
    tilted = 2.0 * r[:, :, 2] + 0.7 * r[:, :, 0]  # off-plane and not unit length
    np.testing.assert_allclose(g.approach_cos(contacts, tilted), cos, atol=1e-12)
    np.testing.assert_allclose(g.approach_cos(contacts[:, ::-1], r[:, :, 2]), cos, atol=1e-12)


def test_sim_gripper_pose_top_down():
    positions, quats_xyzw = g.sim_gripper_pose(np.array([[0.0, 0.0, 0.05]]), np.eye(4)[:1])
    np.testing.assert_allclose(positions, [[0.0, 0.0, 0.065]], atol=1e-15)
    np.testing.assert_array_equal(quats_xyzw, [[0.0, 0.0, 0.0, 1.0]])
    # The same through contacts with cos = 0: Z is up within the 1e-3 guard.
    centres, quats, _ = g.contacts_to_pose(PAIR_X[None], np.array([0.0]))
    positions, _ = g.sim_gripper_pose(centres, quats)
    np.testing.assert_allclose(positions, centres + g.SIM_OFFSET * TZ_HAND, atol=1e-15)
    np.testing.assert_allclose(positions, [[0.0, 0.0, 0.065]], atol=1e-4)


def test_order_relative_cos_is_continuous_and_consistent():
    """The same physical grasp from either contact order: negate the order-relative cosine."""
    rng = np.random.default_rng(3)
    contacts = rng.uniform(-0.05, 0.05, (200, 2, 3))
    contacts[:100, :, 2] = 0.05  # horizontal closing axes: where the canonical frame flips
    contacts[:100, 1, 2] += rng.choice([-1e-9, 1e-9], 100)
    ordered = rng.uniform(-1, 1, 200)
    _, q, _ = g.contacts_to_pose(contacts, g.ordered_to_canonical_cos(contacts, ordered))
    swapped = contacts[:, ::-1]
    _, q_swapped, _ = g.contacts_to_pose(swapped, g.ordered_to_canonical_cos(swapped, -ordered))
    assert np.allclose(g.rotation_angle(q, q_swapped, symmetric=True), 0.0, atol=2e-3)
    # a hair of height either way: the same order-relative cosine gives the same approach
    a = contacts[:1].copy()
    a[0, 1, 2] = 0.05 + 1e-9
    b = a.copy()
    b[0, 1, 2] = 0.05 - 1e-9
    za = g.quat_wxyz_to_matrix(g.contacts_to_pose(a, g.ordered_to_canonical_cos(a, [0.6]))[1])[
        0, :, 2
    ]
    zb = g.quat_wxyz_to_matrix(g.contacts_to_pose(b, g.ordered_to_canonical_cos(b, [0.6]))[1])[
        0, :, 2
    ]
    assert np.allclose(za, zb, atol=1e-3)
    assert g.ordered_to_canonical_cos(a, [0.6]) == -g.ordered_to_canonical_cos(b, [0.6])
