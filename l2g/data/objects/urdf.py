"""Simulator object models.

An object's simulator model is a URDF with one link whose collision geometry is an OBJ
file with one `o` block per convex part (pybullet builds one convex hull per block, so a
concave object keeps its cavities open). Inertial values follow the GPNet simulator
(REFERENCE.md): mass = volume [m^3] * density [kg/m^3], inertia diag(0.001) at the
centre of mass. The default density, 2 kg/m^3 (the authors' 2000 * 0.001), makes very
light objects; resting poses are found with a realistic density instead.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from l2g.io import write_text

GPNET_DENSITY = 2.0  # kg/m^3: volume * 2000 * 0.001 in the authors' simulator
INERTIA = 0.001  # kg m^2, diagonal, as the authors' simulator


def write_convex_parts_obj(path: str | os.PathLike, parts: Sequence[trimesh.Trimesh]) -> None:
    """Write convex parts into one OBJ, one `o part<i>` block each (vertex indices global)."""
    lines = []
    offset = 1
    for i, part in enumerate(parts):
        lines.append(f"o part{i}")
        lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in part.vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in part.faces)
        offset += len(part.vertices)
    write_text(path, "\n".join(lines) + "\n")


def read_convex_parts_obj(path: str | os.PathLike) -> list[np.ndarray]:
    """Read back the vertices of each `o` block of a parts OBJ: a list of (V_i, 3) arrays."""
    parts: list[list[list[float]]] = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("o "):
            parts.append([])
        elif line.startswith("v "):
            if not parts:
                parts.append([])
            parts[-1].append([float(v) for v in line.split()[1:4]])
    return [np.asarray(p, dtype=np.float64) for p in parts if p]


def write_object_urdf(
    path: str | os.PathLike,
    name: str,
    visual_mesh: str,
    collision_mesh: str,
    mass: float,
    centre_of_mass: Sequence[float],
    lateral_friction: float = 0.5,
    spinning_friction: float = 0.1,
    rolling_friction: float = 0.1,
) -> None:
    """Write the URDF of one object; mesh paths are relative to the URDF's folder."""
    cx, cy, cz = (float(v) for v in centre_of_mass)
    text = f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="object">
    <contact>
      <lateral_friction value="{lateral_friction}"/>
      <spinning_friction value="{spinning_friction}"/>
      <rolling_friction value="{rolling_friction}"/>
    </contact>
    <inertial>
      <origin xyz="{cx:.6f} {cy:.6f} {cz:.6f}" rpy="0 0 0"/>
      <mass value="{mass:.8f}"/>
      <inertia ixx="{INERTIA}" ixy="0" ixz="0" iyy="{INERTIA}" iyz="0" izz="{INERTIA}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="{visual_mesh}"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="{collision_mesh}"/></geometry>
    </collision>
  </link>
</robot>
"""
    write_text(path, text)
