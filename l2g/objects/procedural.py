"""Procedural ShapeNetSem-8-like objects: bowl, bottle, mug, cylinder, cuboid, tissue box,
soda can and toy car, with variety inside each category and held-out parameter bands for
the test split.

Every object is in metres, upright in its natural resting pose, centred at x, y = 0 by
its bounding box, with the bottom at z = 0. Each comes with a watertight mesh (visual and
ray casting) and a list of convex collision parts built with the shape, not by a
decomposition: solids of revolution are cut into profile bands (one convex hull per band
whose 2D profile, hull-filled, stays within PROFILE_TOL), thin-walled rings (a bowl's or a
mug's wall, a can's rim) into angular wedges of those bands (wedge count chosen so a
chord sags by at most ANGULAR_TOL), boxes, wheels, cabins and handle pieces are their own
hulls. Cavities (cup insides, the tissue box's slot recess) stay open by
construction. Measured against CoACD on the same objects (threshold 0.05 / 0.03, 16 / 32
parts): CoACD took 1.5-19 s per object and stayed 2-9 mm from bowls, mugs and cans;
construction takes 0.01-0.1 s and stays within 2 mm (bowls need the most parts: ~85).

Sizes follow ShapeNetSem-8 as the paper scales it (smallest side > 60 mm, largest <
150 mm); each category keeps one extent in about 60-80 mm (or a wall the fingers can
pinch) so that the 85 mm gripper can close across it. All ranges are in RANGES below; the
band of one parameter per category (HELD_OUT) is reserved for the test split: train and
val draw that parameter outside the band, test inside it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from l2g.config import CATEGORIES
from l2g.objects.collision import convex_hull, from_manifold, to_manifold

SPLITS = ("train", "val", "test")

N_THETA = 32  # angular segments of every solid of revolution (a 74 mm radius sags 0.36 mm)
PROFILE_TOL = 0.0005  # m: how far a part's 2D profile hull may reach outside the profile
ANGULAR_TOL = 0.0015  # m: sag allowed where a wedge's hull replaces an inner arc by a chord
EXCESS_STEP = 0.0003  # m: sampling step along profile hulls when measuring their excess
PROFILE_POINTS = 24  # samples along each curved profile segment

# Every generator parameter of every category: (low, high), uniform. Lengths in metres.
RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "bowl": {
        "rim_diameter": (0.100, 0.148),
        "height": (0.062, 0.080),
        "foot_ratio": (0.30, 0.60),  # flat foot radius / rim radius
        "wall_exponent": (1.3, 3.2),  # superellipse exponent: <2 conical, 2 round, >2 boxy
        "wall": (0.003, 0.007),  # wall thickness (at the bottom and the rim)
    },
    "bottle": {
        "diameter": (0.062, 0.080),
        "height": (0.110, 0.148),
        "body_fraction": (0.40, 0.62),  # body height / height
        "waist": (-0.02, 0.08),  # relative narrowing of the body's middle (<0: bulge)
        "base_bevel": (0.002, 0.006),
        "shoulder_fraction": (0.35, 0.80),  # of the height above the body, without the cap
        "shoulder_exponent": (1.2, 3.5),
        "neck_ratio": (0.20, 0.50),  # neck radius / body radius
        "cap_height": (0.008, 0.016),
        "cap_step": (0.001, 0.003),  # cap radius - neck radius
    },
    "mug": {
        "aspect": (0.85, 1.40),  # height / rim diameter
        "rim_diameter": (0.062, 0.080),
        "height": (0.062, 0.110),
        "taper": (0.0, 0.008),  # rim radius - base radius
        "wall": (0.003, 0.006),
        "bottom": (0.004, 0.008),
        "corner": (0.002, 0.010),  # bottom rounding width beyond the wall thickness
        "corner_exponent": (2.5, 5.0),
        "handle_span": (0.45, 0.75),  # handle attachment span / height
        "handle_top_gap": (0.005, 0.014),  # rim to the handle's top edge
        "handle_reach": (0.020, 0.034),  # from the wall's outer surface to the handle's centre line
        "handle_exponent": (2.0, 3.0),
        "handle_width": (0.004, 0.007),  # half width, along the cup's tangent
        "handle_thickness": (0.003, 0.0055),  # half thickness, in the handle's plane
    },
    "cylinder": {
        "aspect": (0.80, 1.85),  # height / diameter
        "diameter": (0.062, 0.080),
        "height": (0.062, 0.148),
        "bevel": (0.0, 0.003),
    },
    "cuboid": {
        "width": (0.062, 0.080),  # the short horizontal side
        "aspect": (1.00, 1.85),  # depth / width
        "height": (0.062, 0.148),
        "bevel": (0.0, 0.004),
    },
    "tissue_box": {
        "width": (0.062, 0.080),
        "length": (0.080, 0.148),
        "height": (0.062, 0.130),
        "slot_depth": (0.012, 0.030),  # the recess under the opening; below it, tissues
        "slot_length": (0.45, 0.75),  # / length
        "slot_width": (0.012, 0.025),
    },
    "soda_can": {
        "aspect": (1.40, 2.05),  # height / diameter
        "diameter": (0.062, 0.074),
        "height": (0.062, 0.148),
        "bottom_ratio": (0.72, 0.85),  # standing ring radius / body radius
        "bottom_height": (0.004, 0.010),
        "top_ratio": (0.80, 0.90),  # lid radius / body radius
        "top_height": (0.006, 0.014),
        "rim_height": (0.0015, 0.003),
        "rim_width": (0.0015, 0.003),
        "lid_depth": (0.003, 0.006),  # lid below the rim's top
        "lid_slope": (0.0005, 0.002),
    },
    "toy_car": {
        "length": (0.100, 0.148),
        "width": (0.062, 0.080),
        "height": (0.062, 0.080),
        "wheel_radius": (0.011, 0.018),
        "wheel_width": (0.008, 0.016),
        "clearance": (0.5, 0.9),  # body bottom / wheel radius
        "body_height": (0.022, 0.035),
        "body_inset": (0.002, 0.008),  # body side inside the wheels' outer faces
        "overhang": (0.005, 0.020),  # body end beyond the wheel
        "hood": (0.003, 0.015),  # bevel of the body's top front edge
        "trunk": (0.003, 0.015),  # bevel of the body's top rear edge
        "cabin_fraction": (0.30, 0.75),  # cabin length / length
        "cabin_offset": (-0.15, 0.15),  # cabin centre / length, along x (+x: front)
        "cabin_inset": (0.002, 0.006),
        "front_window": (0.10, 0.35),  # windscreen run / cabin length
        "rear_window": (0.10, 0.35),
    },
}

# The parameter band reserved for the test split, per category: train and val never
# draw inside it, test only inside it (interpolation bands: a test object is new in
# shape, not out of the size range). Where a range is derived (cylinder, can and mug
# heights = aspect x diameter), "height" is a feasibility bound, not drawn.
HELD_OUT: dict[str, tuple[str, tuple[float, float]]] = {
    "bowl": ("wall_exponent", (1.8, 2.4)),  # round (elliptical) walls; train: conical, boxy
    "bottle": ("neck_ratio", (0.30, 0.38)),  # medium necks; train: thin and wide necks
    "mug": ("aspect", (1.05, 1.20)),  # cup height / diameter
    "cylinder": ("aspect", (1.20, 1.45)),  # height / diameter
    "cuboid": ("aspect", (1.30, 1.50)),  # depth / width of the footprint
    "tissue_box": ("length", (0.105, 0.120)),  # box length
    "soda_can": ("aspect", (1.65, 1.80)),  # height / diameter
    "toy_car": ("cabin_fraction", (0.45, 0.60)),  # cabin length / car length
}

# Categorical variety (not held out): tissue-box slot outlines.
SLOT_SHAPES = ("rect", "stadium", "ellipse")


@dataclass
class ProceduralObject:
    """A generated object: watertight mesh, convex collision parts, and its parameters."""

    category: str
    mesh: trimesh.Trimesh
    parts: list[trimesh.Trimesh]
    params: dict = field(default_factory=dict)


def generate(category: str, rng: np.random.Generator, split: str = "train") -> ProceduralObject:
    """One object of `category`, its parameters drawn with rng for `split`.

    train and val draw the held-out parameter (HELD_OUT) outside its band, test inside.
    """
    if category not in _BUILDERS:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    draw = _Drawer(category, rng, split)
    mesh, parts = _BUILDERS[category](draw)
    mesh, parts = _rest_on_origin(mesh, parts)
    params = dict(draw.params, held_out=HELD_OUT[category][0])
    return ProceduralObject(category, mesh, parts, params)


def make_procedural_specs(counts: dict[str, int], seed: int) -> list[dict]:
    """The object list of a procedural set: counts maps split -> objects per category.

    Ids number each category's objects across the splits in the order train, val, test
    ("bottle-000", ...). Each object's seed comes from SeedSequence((seed, category
    index, split index, index within the split)), so an object never depends on the
    others nor on how many objects the other splits have.
    """
    unknown = set(counts) - set(SPLITS)
    if unknown:
        raise ValueError(f"unknown splits {sorted(unknown)}; expected some of {SPLITS}")
    specs = []
    for c, category in enumerate(CATEGORIES):
        number = 0
        for s, split in enumerate(SPLITS):
            for i in range(int(counts.get(split, 0))):
                state = np.random.SeedSequence((seed, c, s, i)).generate_state(1)[0]
                specs.append(
                    {
                        "id": f"{category}-{number:03d}",
                        "category": category,
                        "split": split,
                        "index": i,
                        "seed": int(state),
                    }
                )
                number += 1
    return specs


def generate_from_spec(spec: dict) -> ProceduralObject:
    """generate() for one entry of make_procedural_specs."""
    return generate(spec["category"], np.random.default_rng(spec["seed"]), spec["split"])


class _Drawer:
    """Draws the parameters of one object from RANGES, honouring the held-out band."""

    def __init__(self, category: str, rng: np.random.Generator, split: str):
        self.category, self.rng, self.split = category, rng, split
        self.params: dict = {}

    def __call__(self, name: str, low: float | None = None, high: float | None = None) -> float:
        """Draw `name`; low/high narrow its range (feasibility given earlier draws)."""
        lo, hi = RANGES[self.category][name]
        lo = lo if low is None else max(lo, low)
        hi = hi if high is None else min(hi, high)
        held_name, (b_lo, b_hi) = HELD_OUT[self.category]
        if name == held_name:
            if self.split == "test":
                lo, hi = max(lo, b_lo), min(hi, b_hi)
                value = self.rng.uniform(lo, hi)
            else:
                below, above = max(b_lo - lo, 0.0), max(hi - b_hi, 0.0)
                u = self.rng.uniform(0.0, below + above)
                value = lo + u if u < below else b_hi + (u - below)
        else:
            value = self.rng.uniform(lo, hi)
        self.params[name] = float(value)
        return float(value)

    def choice(self, name: str, options: tuple[str, ...]) -> str:
        value = options[int(self.rng.integers(len(options)))]
        self.params[name] = value
        return value


# ---------------------------------------------------------------- solids of revolution


def revolve(profile: np.ndarray, n_theta: int = N_THETA) -> trimesh.Trimesh:
    """Watertight solid of revolution about z of a closed profile loop (P, 2) of (r, z).

    Points with r = 0 become single vertices on the axis; the loop may run along the
    axis (those edges make no faces). Vertex j of every ring is at angle 2 pi j / n_theta.
    """
    loop = _clean_loop(np.asarray(profile, dtype=np.float64))
    on_axis = loop[:, 0] <= 1e-12
    theta = 2.0 * np.pi * np.arange(n_theta) / n_theta
    cos, sin = np.cos(theta), np.sin(theta)
    vertices, rings = [], []
    count = 0
    for (r, z), pole in zip(loop, on_axis, strict=True):
        if pole:
            vertices.append([[0.0, 0.0, z]])
            rings.append(np.full(n_theta, count))
            count += 1
        else:
            vertices.append(np.column_stack([r * cos, r * sin, np.full(n_theta, z)]))
            rings.append(count + np.arange(n_theta))
            count += n_theta
    faces = []
    for k in range(len(loop)):
        k1 = (k + 1) % len(loop)
        if on_axis[k] and on_axis[k1]:
            continue
        a, b = rings[k], rings[k1]
        c, d = np.roll(b, -1), np.roll(a, -1)
        if not on_axis[k1]:
            faces.append(np.column_stack([a, b, c]))
        if not on_axis[k]:
            faces.append(np.column_stack([a, c, d]))
    mesh = trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _clean_loop(loop: np.ndarray) -> np.ndarray:
    """Drop repeated points and axis points between two axis neighbours (cyclic)."""
    keep = np.linalg.norm(loop - np.roll(loop, 1, axis=0), axis=1) > 1e-10
    loop = loop[keep]
    axis = loop[:, 0] <= 1e-12
    interior = axis & np.roll(axis, 1) & np.roll(axis, -1)
    return loop[~interior]


def revolved_parts(
    outer: np.ndarray,
    inner: np.ndarray,
    n_theta: int = N_THETA,
    profile_tol: float = PROFILE_TOL,
    angular_tol: float = ANGULAR_TOL,
) -> list[trimesh.Trimesh]:
    """Convex parts of the solid of revolution between paired profile chains (M, 2).

    Level k pairs outer[k] with inner[k] (the axis, r = 0, for a solid); segment k is the
    quad between levels k and k + 1. Consecutive segments are merged greedily into a
    piece while the piece stays convex within profile_tol:
    - a "core" piece (revolved whole: one part) when the hull of its profile and its
      mirror image about the axis adds at most profile_tol; pieces that touch the axis
      must be core;
    - else a "ring" piece (a wall), cut into angular wedges; the wedge count is the
      smallest (>= 8, dividing n_theta) whose chord sag on the inner radius is
      <= angular_tol.
    Parts are hulls of the mesh's own vertices (same angles as revolve()).
    """
    outer, inner = np.asarray(outer, np.float64), np.asarray(inner, np.float64)
    theta = 2.0 * np.pi * np.arange(n_theta + 1) / n_theta
    parts = []
    a, m = 0, len(outer)
    while a < m - 1:
        kind = _piece_kind(outer, inner, a, a + 1, profile_tol)
        if kind is None:
            kind = "core" if np.any(inner[a : a + 2, 0] <= 1e-12) else "ring"
        b = a + 1
        while b < m - 1 and _piece_kind(outer, inner, a, b + 1, profile_tol) == kind:
            b += 1
        section = np.vstack([outer[a : b + 1], inner[a : b + 1]])
        if kind == "core":
            parts.append(convex_hull(_spin(section, theta[:-1])))
        else:
            r_in = float(inner[a : b + 1, 0].max())
            wedges = _wedge_count(r_in, n_theta, angular_tol)
            step = n_theta // wedges
            for w in range(wedges):
                parts.append(convex_hull(_spin(section, theta[w * step : (w + 1) * step + 1])))
        a = b
    return parts


def _piece_kind(outer, inner, a, b, tol) -> str | None:
    loop = np.vstack([outer[a : b + 1], inner[a : b + 1][::-1]])
    if hull_excess(loop, mirror=True) <= tol:
        return "core"
    if np.any(inner[a : b + 1, 0] <= 1e-12):
        return None
    return "ring" if hull_excess(loop) <= tol else None


def _wedge_count(r_in: float, n_theta: int, tol: float) -> int:
    for wedges in (8, 12, 16, 24, 32, 48, 64):
        if n_theta % wedges == 0 and r_in * (1.0 - np.cos(np.pi / wedges)) <= tol:
            return wedges
    return n_theta


def hull_excess(loop: np.ndarray, mirror: bool = False) -> float:
    """How far (m) the 2D convex hull of a polygon region reaches outside it.

    loop: (P, 2) polygon; with mirror, the region is the polygon and its mirror image
    about x = 0 (the cross-section of a solid of revolution, whose 3D hull is the
    revolved 2D hull of that). The hull's outline is sampled every EXCESS_STEP and the
    largest distance from a sample to the region is returned (0 for a convex region).
    """
    loop = np.asarray(loop, dtype=np.float64)
    points = np.vstack([loop, loop * [-1.0, 1.0]]) if mirror else loop
    try:
        corners = points[ConvexHull(points).vertices]
    except QhullError:
        return 0.0
    ends = np.roll(corners, -1, axis=0)
    counts = np.clip(np.ceil(np.linalg.norm(ends - corners, axis=1) / EXCESS_STEP), 1, 400)
    t = np.concatenate([np.arange(c) / c for c in counts.astype(int)])
    start = np.repeat(corners, counts.astype(int), axis=0)
    samples = start + t[:, None] * (np.repeat(ends, counts.astype(int), axis=0) - start)
    if mirror:
        samples[:, 0] = np.abs(samples[:, 0])
    return float(_region_distance(samples, loop).max())


def _region_distance(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """(N,) distance from 2D points to the region inside a polygon loop (0 inside)."""
    a, b = loop, np.roll(loop, -1, axis=0)
    ab = b - a
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-30), 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * ab, axis=-1).min(axis=1)
    y = points[:, None, 1]
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    x_at = a[None, :, 0] + (y - a[None, :, 1]) * ab[None, :, 0] / np.where(
        ab[None, :, 1] == 0, 1e-30, ab[None, :, 1]
    )
    inside = (crosses & (points[:, None, 0] < x_at)).sum(axis=1) % 2 == 1
    return np.where(inside, 0.0, dist)


def _spin(section: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """3D points of profile points (P, 2) at angles (T,): (P * T, 3), axis points once."""
    r, z = section[:, 0], section[:, 1]
    pts = np.stack(
        [
            r[:, None] * np.cos(theta),
            r[:, None] * np.sin(theta),
            np.repeat(z[:, None], len(theta), 1),
        ],
        axis=-1,
    ).reshape(-1, 3)
    return np.unique(np.round(pts, 12), axis=0)


def _axis_pairs(outer: np.ndarray) -> np.ndarray:
    """The axis points (0, z) paired with an outer chain: the inner chain of a solid."""
    return np.column_stack([np.zeros(len(outer)), outer[:, 1]])


def _solid_of_revolution(outer: np.ndarray) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """Mesh and convex parts of the solid swept by an outer profile chain (M, 2) (r, z)."""
    axis = _axis_pairs(outer)
    return revolve(np.vstack([outer, axis[::-1]])), revolved_parts(outer, axis)


def _ease(n: int) -> np.ndarray:
    """n parameters in [0, 1], denser near both ends (where profile curvature is high)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, n))


def _superellipse(n: int, exponent: float) -> tuple[np.ndarray, np.ndarray]:
    """Quarter superellipse from (0, 0) (horizontal tangent) to (1, 1) (vertical tangent)."""
    phi = 0.5 * np.pi * _ease(n)
    s = np.sin(phi) ** (2.0 / exponent)
    c = 1.0 - np.cos(phi) ** (2.0 / exponent)
    return s, c


def _shell_chains(
    r_foot: float,
    reach: float,
    height: float,
    exponent: float,
    wall: float,
    bottom: float,
    taper: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Paired outer/inner chains of an open shell (bowl, cup) with a flat foot.

    Outer wall: a quarter superellipse from the foot (r_foot, 0) to the rim (r_foot +
    reach + taper, height); the inner wall is the same curve with reach - wall and
    height - bottom, from (r_foot, bottom): the wall is `wall` thick at the rim
    (horizontally) and `bottom` thick at the foot (vertically), a little thinner (>= ~0.7x)
    where it runs diagonally. taper adds a linear widening with height (mugs).
    """
    s, c = _superellipse(PROFILE_POINTS, exponent)
    outer = np.column_stack([r_foot + reach * s + taper * c, height * c])
    inner = np.column_stack(
        [r_foot + (reach - wall) * s + taper * c, bottom + (height - bottom) * c]
    )
    return (
        np.vstack([[0.0, 0.0], outer]),
        np.vstack([[0.0, bottom], inner]),
    )


def _shell_mesh(outer: np.ndarray, inner: np.ndarray) -> trimesh.Trimesh:
    return revolve(np.vstack([outer, inner[::-1]]))


# ---------------------------------------------------------------- categories


def _bowl(draw: _Drawer):
    radius = draw("rim_diameter") / 2.0
    height = draw("height")
    r_foot = radius * draw("foot_ratio")
    exponent = draw("wall_exponent")
    wall = draw("wall")
    outer, inner = _shell_chains(r_foot, radius - r_foot, height, exponent, wall, wall)
    return _shell_mesh(outer, inner), revolved_parts(outer, inner)


def _bottle(draw: _Drawer):
    radius = draw("diameter") / 2.0
    height = draw("height")
    z_body = height * draw("body_fraction")
    waist = draw("waist")
    bevel = draw("base_bevel")
    shoulder_fraction = draw("shoulder_fraction")
    shoulder_exp = draw("shoulder_exponent")
    r_neck = radius * draw("neck_ratio")
    cap = draw("cap_height")
    step = draw("cap_step")
    phi = np.linspace(0.0, 0.5 * np.pi, 5)
    base = np.column_stack([radius - bevel + bevel * np.sin(phi), bevel - bevel * np.cos(phi)])
    zb = np.linspace(bevel, z_body, PROFILE_POINTS)
    body = np.column_stack(
        [radius * (1.0 - waist * np.sin(np.pi * (zb - bevel) / (z_body - bevel))), zb]
    )
    z_neck = height - cap
    h_shoulder = shoulder_fraction * (z_neck - z_body)
    s, c = _superellipse(PROFILE_POINTS, shoulder_exp)
    shoulder = np.column_stack([r_neck + (radius - r_neck) * (1.0 - s), z_body + h_shoulder * c])
    r_cap = r_neck + step
    top = np.array(
        [
            [r_neck, z_neck],
            [r_cap, z_neck],
            [r_cap, height - 0.001],
            [r_cap - 0.001, height],
            [0.0, height],
        ]
    )
    outer = np.vstack([[0.0, 0.0], base, body[1:], shoulder[1:], top])
    return _solid_of_revolution(outer)


def _cylinder(draw: _Drawer):
    aspect = draw("aspect")
    lo, hi = RANGES["cylinder"]["height"]
    diameter = draw("diameter", lo / aspect, hi / aspect)
    radius, height = diameter / 2.0, diameter * aspect
    draw.params["height"] = height
    e = draw("bevel")
    outer = np.array(
        [
            [0.0, 0.0],
            [radius - e, 0.0],
            [radius, e],
            [radius, height - e],
            [radius - e, height],
            [0.0, height],
        ]
    )
    return _solid_of_revolution(outer)


def _soda_can(draw: _Drawer):
    aspect = draw("aspect")
    lo, hi = RANGES["soda_can"]["height"]
    diameter = draw("diameter", lo / aspect, hi / aspect)
    radius, height = diameter / 2.0, diameter * aspect
    draw.params["height"] = height
    r_bottom = radius * draw("bottom_ratio")
    h_bottom = draw("bottom_height")
    r_top = radius * draw("top_ratio")
    h_top = draw("top_height")
    h_rim = draw("rim_height")
    w_rim = draw("rim_width")
    z_lid = height - draw("lid_depth")
    r_lid = r_top - w_rim - draw("lid_slope")
    phi = 0.5 * np.pi * _ease(8)
    bottom = np.column_stack(
        [r_bottom + (radius - r_bottom) * np.sin(phi), h_bottom * (1.0 - np.cos(phi))]
    )
    z_taper = height - h_rim - h_top
    taper = np.column_stack([r_top + (radius - r_top) * np.cos(phi), z_taper + h_top * np.sin(phi)])
    outer = np.vstack([[0.0, 0.0], bottom, taper, [[r_top, height]]])
    # Pair levels: the axis below the lid, the rim's inner wall (a line) above it.
    z = np.union1d(outer[1:, 1], [z_lid])
    r_out = np.interp(z, outer[1:, 1], outer[1:, 0])
    below = z <= z_lid
    r_in = r_lid + (r_top - w_rim - r_lid) * (z - z_lid) / (height - z_lid)
    outer_p = np.column_stack([np.r_[0.0, r_out], np.r_[0.0, z]])
    inner_p = np.column_stack([np.r_[0.0, np.where(below, 0.0, r_in)], np.r_[0.0, z]])
    # The lid level appears twice: on the axis, then at the lid's edge.
    k = int(below.sum())
    outer_p = np.insert(outer_p, k + 1, outer_p[k], axis=0)
    inner_p = np.insert(inner_p, k + 1, [r_lid, z_lid], axis=0)
    return revolve(np.vstack([outer_p, inner_p[::-1]])), revolved_parts(outer_p, inner_p)


def _mug(draw: _Drawer):
    aspect = draw("aspect")
    lo, hi = RANGES["mug"]["height"]
    diameter = draw("rim_diameter", lo / aspect, hi / aspect)
    radius, height = diameter / 2.0, diameter * aspect
    draw.params["height"] = height
    taper = draw("taper")
    wall = draw("wall")
    bottom = draw("bottom")
    reach = wall + 0.002 + draw("corner")
    exponent = draw("corner_exponent")
    r_foot = radius - taper - reach
    outer, inner = _shell_chains(r_foot, reach, height, exponent, wall, bottom, taper)
    cup = _shell_mesh(outer, inner)
    parts = revolved_parts(outer, inner)

    half_t = draw("handle_thickness")
    half_w = draw("handle_width")
    z_top = height - draw("handle_top_gap") - half_t
    # The handle's lower edge stays >= 3 mm above the table.
    span = draw("handle_span", high=(z_top - half_t - 0.003) / height) * height
    z_bot = z_top - span
    handle_reach = draw("handle_reach")
    handle_exp = draw("handle_exponent")

    def mid_wall(z):
        r_o = np.interp(z, outer[1:, 1], outer[1:, 0])
        r_i = np.interp(z, inner[1:, 1], inner[1:, 0])
        return 0.5 * (r_o + r_i), r_o

    phi = np.linspace(0.5 * np.pi, -0.5 * np.pi, PROFILE_POINTS)
    zc, b = 0.5 * (z_top + z_bot), 0.5 * span
    pz = zc + b * np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** (2.0 / handle_exp)
    r_mid, r_out = mid_wall(pz)
    px = r_mid + (r_out - r_mid + handle_reach) * np.abs(np.cos(phi)) ** (2.0 / handle_exp)
    path = np.column_stack([px, np.zeros_like(px), pz])
    handle, handle_parts = _tube(path, half_w, half_t)
    mesh = from_manifold(to_manifold(cup) + to_manifold(handle))
    return mesh, parts + handle_parts


def _tube(path: np.ndarray, half_w: float, half_t: float, sections: int = 12):
    """A capped tube of elliptical section along a planar (x-z) path (P, 3), and its
    convex parts: runs of path segments whose hull bulges by at most PROFILE_TOL."""
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 2], np.zeros(len(path)), tangent[:, 0]])
    binormal = np.array([0.0, 1.0, 0.0])
    a = 2.0 * np.pi * np.arange(sections) / sections
    rings = (
        path[:, None, :]
        + half_t * np.cos(a)[None, :, None] * normal[:, None, :]
        + half_w * np.sin(a)[None, :, None] * binormal
    )
    n = len(path)
    vertices = np.vstack([rings.reshape(-1, 3), path[0], path[-1]])
    idx = np.arange(n * sections).reshape(n, sections)
    nxt = np.roll(idx, -1, axis=1)
    faces = [
        np.column_stack([idx[:-1].ravel(), idx[1:].ravel(), nxt[1:].ravel()]),
        np.column_stack([idx[:-1].ravel(), nxt[1:].ravel(), nxt[:-1].ravel()]),
        np.column_stack([np.full(sections, n * sections), idx[0], nxt[0]]),
        np.column_stack([np.full(sections, n * sections + 1), nxt[-1], idx[-1]]),
    ]
    tube = trimesh.Trimesh(vertices, np.vstack(faces), process=False)
    if tube.volume < 0:
        tube.invert()
    # The bend's inner side, in the path's plane, decides how far a run's hull bulges.
    inner_edge = (path - half_t * normal)[:, [0, 2]]
    outer_edge = (path + half_t * normal)[:, [0, 2]]
    parts, start = [], 0
    while start < n - 1:
        end = start + 1
        while end < n - 1:
            run = slice(start, end + 2)
            if hull_excess(np.vstack([outer_edge[run], inner_edge[run][::-1]])) > PROFILE_TOL:
                break
            end += 1
        parts.append(convex_hull(rings[start : end + 1].reshape(-1, 3)))
        start = end
    return tube, parts


def _cuboid(draw: _Drawer):
    width = draw("width")
    depth = width * draw("aspect")
    height = draw("height")
    e = draw("bevel")
    hull = convex_hull(_bevelled_box(width, depth, height, e))
    draw.params["depth"] = depth
    return hull, [hull.copy()]


def _bevelled_box(a: float, b: float, c: float, e: float) -> np.ndarray:
    """Corner points of an a x b x c box on z = 0 with all edges chamfered by e."""
    boxes = [
        (a / 2, b / 2 - e, 0.0 + e, c - e),
        (a / 2 - e, b / 2, 0.0 + e, c - e),
        (a / 2 - e, b / 2 - e, 0.0, c),
    ]
    return np.vstack([_box_corners(x, y, z0, z1) for x, y, z0, z1 in boxes])


def _box_corners(hx: float, hy: float, z0: float, z1: float, x0: float = 0.0) -> np.ndarray:
    s = np.array([[i, j] for i in (-1, 1) for j in (-1, 1)], dtype=np.float64)
    xy = s * [hx, hy] + [x0, 0.0]
    return np.vstack([np.column_stack([xy, np.full(4, z0)]), np.column_stack([xy, np.full(4, z1)])])


def _tissue_box(draw: _Drawer):
    """A full tissue box: a closed box whose top has a slot opening onto a recess of
    `slot_depth`, solid below it (the tissues). A hollow box would make every wall pinch
    a candidate whose inner finger sits in a closed cavity no finger can reach."""
    width = draw("width")
    length = draw("length")
    height = draw("height")
    depth = draw("slot_depth")
    slot_len = draw("slot_length") * length
    slot_w = draw("slot_width")
    shape = draw.choice("slot_shape", SLOT_SHAPES)
    slot = _slot_outline(shape, slot_len, slot_w)
    hx, hy = width / 2.0, length / 2.0

    outer = convex_hull(_box_corners(hx, hy, 0.0, height))
    opening = convex_hull(_prism(slot, height - depth, height + 0.001))
    mesh = from_manifold(to_manifold(outer) - to_manifold(opening))
    parts = [convex_hull(_box_corners(hx, hy, 0.0, height - depth))]
    parts += [convex_hull(_prism(p, height - depth, height)) for p in _plate_sectors(slot, hx, hy)]
    return mesh, parts


def _slot_outline(shape: str, length: float, width: float) -> np.ndarray:
    """Counter-clockwise convex outline (P, 2) of the slot, long along y, centred."""
    if shape == "rect":
        hx, hy = width / 2.0, length / 2.0
        return np.array([[hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
    if shape == "ellipse":
        a = 2.0 * np.pi * np.arange(20) / 20
        return np.column_stack([width / 2.0 * np.cos(a), length / 2.0 * np.sin(a)])
    r, straight = width / 2.0, (length - width) / 2.0
    a = np.linspace(0.0, np.pi, 9)
    top = np.column_stack([r * np.cos(a), straight + r * np.sin(a)])
    return np.vstack([top, -top])


def _prism(outline: np.ndarray, z0: float, z1: float) -> np.ndarray:
    n = len(outline)
    return np.vstack(
        [np.column_stack([outline, np.full(n, z0)]), np.column_stack([outline, np.full(n, z1)])]
    )


def _plate_sectors(hole: np.ndarray, hx: float, hy: float) -> list[np.ndarray]:
    """Convex pieces of the rectangle [-hx, hx] x [-hy, hy] minus a convex hole around the
    origin: one sector per hole edge, bounded by the rays through its ends; runs of
    sectors are merged while their hull reaches at most PROFILE_TOL into the hole."""

    def to_rim(p):
        return p * min(hx / max(abs(p[0]), 1e-12), hy / max(abs(p[1]), 1e-12))

    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    corner_angle = np.arctan2(corners[:, 1], corners[:, 0]) % (2 * np.pi)
    n = len(hole)

    def sector(i, j):
        """Outline (ccw) of the piece spanning hole edges i .. j - 1 (cyclic)."""
        inner = hole[[(i + k) % n for k in range(j - i + 1)]]
        a0 = np.arctan2(inner[0, 1], inner[0, 0]) % (2 * np.pi)
        sweep = (np.arctan2(inner[-1, 1], inner[-1, 0]) - a0) % (2 * np.pi)
        offset = (corner_angle - a0) % (2 * np.pi)
        inside = np.flatnonzero(offset < sweep)
        rim = corners[inside[np.argsort(-offset[inside])]]
        return np.vstack([inner, to_rim(inner[-1]), rim, to_rim(inner[0])])

    pieces, i = [], 0
    while i < n:
        j = i + 1
        while j < n and hull_excess(sector(i, j + 1)) <= PROFILE_TOL:
            j += 1
        pieces.append(sector(i, j))
        i = j
    return pieces


def _toy_car(draw: _Drawer):
    length = draw("length")
    width = draw("width")
    height = draw("height")
    r_wheel = draw("wheel_radius")
    w_wheel = draw("wheel_width")
    clearance = r_wheel * draw("clearance")
    body_h = draw("body_height", 2.0 * r_wheel - clearance + 0.004)
    inset = draw("body_inset", high=w_wheel - 0.003)
    overhang = draw("overhang")
    hood = draw("hood")
    trunk = draw("trunk")
    cabin_frac = draw("cabin_fraction")
    cabin_x = draw("cabin_offset") * length
    cabin_inset = draw("cabin_inset")
    front_window = draw("front_window")
    rear_window = draw("rear_window")

    hl, hw = length / 2.0, width / 2.0 - inset
    z0, z1 = clearance, clearance + body_h
    e = 0.002
    body = np.vstack(
        [
            _box_corners(hl - e, hw - e, z0, z0)[:4],
            _box_corners(hl, hw, z0 + 0.5 * body_h, z0 + 0.5 * body_h)[:4],
            _box_corners(hl - (hood + trunk) / 2, hw - e, z1, z1, x0=(trunk - hood) / 2)[:4],
        ]
    )
    cabin_len = cabin_frac * length
    x_max = hl - cabin_len / 2 - hood
    cabin_x = float(np.clip(cabin_x, min(-hl + cabin_len / 2 + trunk, x_max), x_max))
    cabin_top_len = cabin_len * (1.0 - front_window - rear_window)
    cabin_w = hw - cabin_inset
    top_x = cabin_x + cabin_len * (rear_window - front_window) / 2.0
    cabin = np.vstack(
        [
            _box_corners(cabin_len / 2, cabin_w, z1 - 0.001, z1 - 0.001, x0=cabin_x)[:4],
            _box_corners(cabin_top_len / 2, cabin_w - 0.002, height, height, x0=top_x)[:4],
        ]
    )
    wheel = trimesh.creation.cylinder(radius=r_wheel, height=w_wheel, sections=32)
    wheel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    x_wheel = hl - overhang - r_wheel
    y_wheel = width / 2.0 - w_wheel / 2.0
    solids = [convex_hull(body), convex_hull(cabin)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            solids.append(convex_hull(wheel.vertices + [sx * x_wheel, sy * y_wheel, r_wheel]))
    union = to_manifold(solids[0])
    for solid in solids[1:]:
        union = union + to_manifold(solid)
    return from_manifold(union), solids


def _rest_on_origin(mesh: trimesh.Trimesh, parts: list[trimesh.Trimesh]):
    """Translate mesh and parts: bounding-box centre at x, y = 0, bottom at z = 0."""
    lo, hi = mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    mesh = trimesh.Trimesh(mesh.vertices + shift, mesh.faces, process=False)
    moved = [trimesh.Trimesh(p.vertices + shift, p.faces, process=False) for p in parts]
    return mesh, moved


_BUILDERS: dict[str, Callable] = {
    "bowl": _bowl,
    "bottle": _bottle,
    "mug": _mug,
    "cylinder": _cylinder,
    "cuboid": _cuboid,
    "tissue_box": _tissue_box,
    "soda_can": _soda_can,
    "toy_car": _toy_car,
}
