"""Procedural ShapeNetSem-8-like objects: bowl, bottle, mug, cylinder, cuboid, tissue box,
soda can and toy car, with variety inside each category and held-out parameter bands for
the test split.

Every object is in metres, upright in its natural resting pose, centred at x, y = 0 by its
bounding box, with the bottom at z = 0. Each comes with a watertight mesh (visual and ray
casting) and a list of convex collision parts built with the shape (the pieces in
l2g/data/objects/shapes.py), not by a decomposition: solids of revolution are cut into profile
bands (one convex hull per band whose 2D profile, hull-filled, stays within PROFILE_TOL),
thin-walled rings (a bowl's or a mug's wall, a can's rim) into angular wedges of those bands
(wedge count chosen so a chord sags by at most ANGULAR_TOL), boxes, wheels, cabins and
handle pieces are their own hulls. Cavities (cup insides, the tissue box's slot recess) stay
open by construction. Measured against CoACD on the same objects (threshold 0.05 / 0.03, 16
/ 32 parts): CoACD took 1.5-19 s per object and stayed 2-9 mm from bowls, mugs and cans;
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

from l2g.config import CATEGORIES
from l2g.data.objects.collision import convex_hull, from_manifold, to_manifold
from l2g.data.objects.shapes import (
    PROFILE_POINTS,
    bevelled_box,
    box_corners,
    ease,
    plate_sectors,
    prism,
    rest_on_origin,
    revolve,
    revolved_parts,
    shell_chains,
    shell_mesh,
    slot_outline,
    solid_of_revolution,
    superellipse,
    tube,
)

SPLITS = ("train", "val", "test")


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
    mesh, parts = rest_on_origin(mesh, parts)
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


# ---------------------------------------------------------------- categories


def _bowl(draw: _Drawer):
    radius = draw("rim_diameter") / 2.0
    height = draw("height")
    r_foot = radius * draw("foot_ratio")
    exponent = draw("wall_exponent")
    wall = draw("wall")
    outer, inner = shell_chains(r_foot, radius - r_foot, height, exponent, wall, wall)
    return shell_mesh(outer, inner), revolved_parts(outer, inner)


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
    s, c = superellipse(PROFILE_POINTS, shoulder_exp)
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
    return solid_of_revolution(outer)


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
    return solid_of_revolution(outer)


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
    phi = 0.5 * np.pi * ease(8)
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
    outer, inner = shell_chains(r_foot, reach, height, exponent, wall, bottom, taper)
    cup = shell_mesh(outer, inner)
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
    handle, handle_parts = tube(path, half_w, half_t)
    mesh = from_manifold(to_manifold(cup) + to_manifold(handle))
    return mesh, parts + handle_parts


def _cuboid(draw: _Drawer):
    width = draw("width")
    depth = width * draw("aspect")
    height = draw("height")
    e = draw("bevel")
    hull = convex_hull(bevelled_box(width, depth, height, e))
    draw.params["depth"] = depth
    return hull, [hull.copy()]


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
    slot = slot_outline(shape, slot_len, slot_w)
    hx, hy = width / 2.0, length / 2.0

    outer = convex_hull(box_corners(hx, hy, 0.0, height))
    opening = convex_hull(prism(slot, height - depth, height + 0.001))
    mesh = from_manifold(to_manifold(outer) - to_manifold(opening))
    parts = [convex_hull(box_corners(hx, hy, 0.0, height - depth))]
    parts += [convex_hull(prism(p, height - depth, height)) for p in plate_sectors(slot, hx, hy)]
    return mesh, parts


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
            box_corners(hl - e, hw - e, z0, z0)[:4],
            box_corners(hl, hw, z0 + 0.5 * body_h, z0 + 0.5 * body_h)[:4],
            box_corners(hl - (hood + trunk) / 2, hw - e, z1, z1, x0=(trunk - hood) / 2)[:4],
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
            box_corners(cabin_len / 2, cabin_w, z1 - 0.001, z1 - 0.001, x0=cabin_x)[:4],
            box_corners(cabin_top_len / 2, cabin_w - 0.002, height, height, x0=top_x)[:4],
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
