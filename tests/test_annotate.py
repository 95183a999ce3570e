"""Antipodal candidates: hand-checked cases on boxes, a sphere and a hollow cylinder."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from l2g.data.annotate import annotate_candidates, pitch_candidates, sample_antipodal_pairs
from l2g.grasp import canonical_contacts, quat_wxyz_to_matrix


def on_table(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    return mesh


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    return on_table(trimesh.creation.box((0.05, 0.05, 0.05)))


def widths(contacts: np.ndarray) -> np.ndarray:
    return np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=-1)


def assert_face_pairs(pairs: dict, half: np.ndarray, centre: np.ndarray) -> None:
    """Every pair joins opposite faces of a box along a face normal."""
    c, n = pairs["contacts"], pairs["normals"]
    np.testing.assert_allclose(n[:, 0], -n[:, 1], atol=1e-12)
    axis = np.argmax(np.abs(n[:, 0]), axis=1)
    np.testing.assert_allclose(np.abs(n[:, 0]).max(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(widths(c), 2 * half[axis], atol=1e-9)
    for k in range(2):  # each contact on the face its normal belongs to
        np.testing.assert_allclose(
            np.einsum("ij,ij->i", c[:, k] - centre, n[:, k]), half[axis], atol=1e-9
        )
    np.testing.assert_allclose(np.cross(c[:, 1] - c[:, 0], n[:, 0]), 0.0, atol=1e-9)


@pytest.mark.parametrize("mu", [0.5, 0.0])
def test_cube_pairs_are_antipodal(cube, mu):
    pairs = sample_antipodal_pairs(cube, 300, np.random.default_rng(0), mu=mu, min_contact_z=-1.0)
    assert pairs["contacts"].shape == pairs["normals"].shape == (300, 2, 3)
    assert_face_pairs(pairs, np.full(3, 0.025), np.array([0.0, 0.0, 0.025]))
    assert int(pairs["n_accepted"]) == int(pairs["n_sampled"])  # every face pair is in reach
    axes = np.argmax(np.abs(pairs["normals"][:, 0]), axis=1)
    assert set(axes) == {0, 1, 2}


def test_no_contact_on_the_face_resting_on_the_table(cube):
    pairs = sample_antipodal_pairs(cube, 300, np.random.default_rng(0))
    assert (pairs["contacts"][..., 2] > 0.002).all()
    axes = np.argmax(np.abs(pairs["normals"][:, 0]), axis=1)
    assert set(axes) == {0, 1}  # the top-bottom pairs would need a finger under the table
    rate = int(pairs["n_accepted"]) / int(pairs["n_sampled"])
    assert rate == pytest.approx(4 / 6, abs=0.06)  # the side faces: 4 of the 6


def test_long_box_never_spans_its_long_side():
    box = on_table(trimesh.creation.box((0.10, 0.05, 0.05)))
    pairs = sample_antipodal_pairs(box, 400, np.random.default_rng(1), max_width=0.085)
    assert len(pairs["contacts"]) == 400
    assert widths(pairs["contacts"]).max() <= 0.085
    assert np.all(np.abs(pairs["normals"][:, 0, 0]) < 1e-12)
    assert_face_pairs(pairs, np.array([0.05, 0.025, 0.025]), np.array([0.0, 0.0, 0.025]))
    rate = int(pairs["n_accepted"]) / int(pairs["n_sampled"])
    # the 10 x 5 sides facing y are 100 of 250 cm^2: the 5 x 5 ends are too far apart and
    # the top-bottom pairs touch the table
    assert rate == pytest.approx(0.4, abs=0.05)


def test_sphere_pairs_pass_through_the_centre():
    sphere = on_table(trimesh.creation.icosphere(subdivisions=3, radius=0.03))
    centre = sphere.bounds.mean(axis=0)
    pairs = sample_antipodal_pairs(sphere, 300, np.random.default_rng(2), mu=0.5)
    c = pairs["contacts"]
    assert len(c) == 300
    np.testing.assert_allclose(widths(c), 0.06, atol=0.001)
    u = (c[:, 1] - c[:, 0]) / widths(c)[:, None]
    miss = np.linalg.norm(np.cross(centre - c[:, 0], u), axis=1)  # line-to-centre distance
    assert miss.max() < sphere.edges_unique_length.max()  # off-centre by less than a facet
    assert np.median(miss) < 0.002
    strict = sample_antipodal_pairs(sphere, 300, np.random.default_rng(2), mu=0.0)
    assert int(strict["n_accepted"]) < int(strict["n_sampled"])  # the cone test rejects some
    np.testing.assert_allclose(
        np.einsum("ij,ij->i", *np.moveaxis(strict["normals"], 1, 0)), -1.0, atol=1e-12
    )


def test_hollow_cylinder_first_vs_enclosing():
    mug = on_table(trimesh.creation.annulus(r_min=0.035, r_max=0.04, height=0.1, sections=32))
    wall = sample_antipodal_pairs(mug, 100, np.random.default_rng(3))
    np.testing.assert_allclose(widths(wall["contacts"]), 0.005, atol=1e-4)
    across = sample_antipodal_pairs(mug, 100, np.random.default_rng(3), second_contact="enclosing")
    assert np.all(widths(across["contacts"]) > 0.078)  # outer wall to outer wall
    radial = np.linalg.norm(across["contacts"][..., :2], axis=-1)
    assert radial.min() > 0.039


def test_too_wide_object_returns_fewer_with_a_warning(cube):
    with pytest.warns(RuntimeWarning, match="found 0 of 10"):
        pairs = sample_antipodal_pairs(
            cube, 10, np.random.default_rng(0), max_width=0.04, max_tries=2
        )
    assert pairs["contacts"].shape == (0, 2, 3)


def test_open_mesh_is_refused(cube):
    open_box = trimesh.Trimesh(cube.vertices, cube.faces[:-2], process=False)
    with pytest.raises(ValueError, match="watertight"):
        sample_antipodal_pairs(open_box, 10, np.random.default_rng(0))


def test_sampling_is_deterministic(cube):
    a = sample_antipodal_pairs(cube, 50, np.random.default_rng(5))
    b = sample_antipodal_pairs(cube, 50, np.random.default_rng(5))
    c = sample_antipodal_pairs(cube, 50, np.random.default_rng(6))
    np.testing.assert_array_equal(a["contacts"], b["contacts"])
    assert not np.array_equal(a["contacts"], c["contacts"])


def test_pitch_candidates_even_angles():
    pairs = np.array(
        [
            [[0.0, 0.0, 0.0], [0.0, 0.0, 0.05]],
            [[0.05, 0.0, 0.02], [0.0, 0.0, 0.02]],
            [[0.0, 0.0, 0.0], [0.03, 0.04, 0.01]],
        ]
    )
    contacts, cos = pitch_candidates(pairs, 5, None, jitter=False)
    assert contacts.shape == (15, 2, 3) and cos.shape == (15,)
    np.testing.assert_allclose(
        cos.reshape(3, 5), np.tile(np.cos(np.linspace(0, np.pi, 5)), (3, 1)), atol=1e-15
    )
    np.testing.assert_array_equal(contacts[::5], canonical_contacts(pairs))
    np.testing.assert_array_equal(contacts[4], contacts[0])
    _, top = pitch_candidates(pairs, 1, None)
    np.testing.assert_allclose(top, 0.0, atol=1e-15)  # one angle: top-down


def test_pitch_candidates_jitter():
    pairs = np.tile([[[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]], (40, 1, 1))
    _, cos = pitch_candidates(pairs, 4, np.random.default_rng(0), jitter=True)
    pitch = np.arccos(cos).reshape(40, 4)
    np.testing.assert_allclose(np.diff(pitch, axis=1), np.pi / 4, atol=1e-7)
    assert np.all((pitch[:, 0] >= 0) & (pitch[:, 0] < np.pi / 4))
    assert np.ptp(pitch[:, 0]) > np.pi / 8  # offsets differ per pair
    _, again = pitch_candidates(pairs, 4, np.random.default_rng(0), jitter=True)
    np.testing.assert_array_equal(cos, again)
    with pytest.raises(ValueError, match="rng"):
        pitch_candidates(pairs, 4, None, jitter=True)


def test_annotate_candidates_on_the_cube(cube):
    out = annotate_candidates(cube, 100, 8, np.random.default_rng(4), mu=0.5, max_width=0.085)
    assert out["contacts"].shape == (104, 2, 3)  # ceil(100 / 8) = 13 pairs x 8 angles
    for key in ("cos", "widths", "pair_index"):
        assert out[key].shape == (104,)
    assert out["centres"].shape == (104, 3) and out["quats_wxyz"].shape == (104, 4)
    np.testing.assert_allclose(out["widths"], 0.05, atol=1e-9)
    np.testing.assert_array_equal(out["pair_index"], np.repeat(np.arange(13), 8))
    np.testing.assert_allclose(out["centres"], out["contacts"].mean(axis=1))
    rot = quat_wxyz_to_matrix(out["quats_wxyz"])
    assert np.all(rot[:, 2, 2] >= -1e-12)  # approach never from below the table
    closing = out["contacts"][:, 0] - out["contacts"][:, 1]
    horizontal = np.abs(closing[:, 2]) < 1e-9
    vertical_z = rot[horizontal][np.abs(out["cos"][horizontal]) < 1e-12][:, :, 2]
    np.testing.assert_allclose(vertical_z, np.broadcast_to([0, 0, 1], vertical_z.shape), atol=1e-6)
    again = annotate_candidates(cube, 100, 8, np.random.default_rng(4), mu=0.5, max_width=0.085)
    for key in out:
        np.testing.assert_array_equal(out[key], again[key])
