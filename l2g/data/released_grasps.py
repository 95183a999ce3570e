"""The released annotations read and written as the authors' code has them (REFERENCE.md,
"Released layout"; l2g/data/released.py is the rest of the layout).

A released grasp is (c1, c2, cos). Its orientation is L2G's getOrientation2
(l2g_core/utils/grasp_utils.py of antoalli/L2G): X = c1 - centre, centre = (c1 + c2) / 2,
kept when its z component is > 0 and negated otherwise, so an exactly horizontal X points from
c1 to c2 (GPNet's getCosAngle measured the cosine against that X: its generator's X axis runs
from c1 to c2 and is flipped only when its z is < 0); then the 0.001 guard, tY, tZ and Z as
l2g.grasp. The suite's canonical order breaks that tie on the sign of x instead
(l2g.grasp), so on import the cosine is negated wherever the authors' X is opposite the
suite's (`to_suite_cos`): the suite's frame of the stored (contacts, cos) is then the
authors' or its finger swap, the same grasp; the stored quaternions are the authors' own
frame. On export the contacts are written in the order whose authors' X is the suite's, and
_q is the authors' frame of what is written, so export -> import -> export keeps every byte.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from l2g.grasp import (
    canonical_contacts,
    canonical_order_kept,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    rotation_angle,
)
from l2g.io import atomic_path

Z_OFFSET = 0.015  # m: the simulator's gripper base sits this far along the gripper's +Z
CORRECTED = "candidate_contact_v2"  # GPNet's corrected contacts, cosines and centres
CENTRE_TOL = 1e-4  # m: a _c this near a convention follows it (the two lie 15 mm apart)
Q_TOL_DEG = 1.0  # a released _q this far from the imported frame (finger swap aside) is counted
_EPS = 1e-12  # torch.nn.functional.normalize's eps


class ReleasedError(ValueError):
    """A released folder or file that cannot be read; the message names it."""


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def authors_kept(contacts: np.ndarray) -> np.ndarray:
    """(G, 2, 3) -> (G,) bool: getOrientation2 keeps X = c1 - centre (its z > 0)."""
    c = np.asarray(contacts, dtype=np.float64)
    centre = (c[:, 0] + c[:, 1]) / 2
    return (c[:, 0] - centre)[:, 2] > 0


def authors_frame(contacts: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """(G, 2, 3) contacts in the file's order and (G,) cosines -> (G, 3, 3) R = [X Y Z]
    (columns), as getOrientation2 computes it (in float64; cos clipped to [-1, 1])."""
    c = np.asarray(contacts, dtype=np.float64)
    cos = np.clip(np.asarray(cos, dtype=np.float64), -1.0, 1.0)
    x = c[:, 0] - (c[:, 0] + c[:, 1]) / 2
    x = _unit(np.where(authors_kept(c)[:, None], x, -x))
    guard = np.abs(x[:, 0] * x[:, 1]) <= 1e-6  # getUniqueGripperX2: not > 1e-6
    x = _unit(np.where(guard[:, None], x + 0.001, x))
    t_y = _unit(np.cross(np.array([0.0, 0.0, 1.0]), x))
    t_z = np.cross(x, t_y)
    z = _unit(cos[:, None] * t_y + np.sqrt(1.0 - cos * cos)[:, None] * t_z)
    y = _unit(np.cross(z, x))
    return np.stack([x, y, z], axis=-1)


def to_suite_cos(contacts: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """The file's cosines (relative to the authors' X of `contacts` as ordered) -> the suite's
    (relative to its canonical X), and back: negated where the two X are opposite."""
    agree = authors_kept(contacts) == canonical_order_kept(contacts)
    return np.where(agree, cos, -np.asarray(cos, dtype=np.float64))


def authors_order(contacts: np.ndarray) -> np.ndarray:
    """(G, 2, 3) any order -> the order to write: the canonical pair, swapped where the
    authors' rule would negate its X (an exactly horizontal closing axis)."""
    canon = canonical_contacts(contacts)
    return np.where(authors_kept(canon)[:, None, None], canon, canon[:, ::-1])


def quat_check(quats: np.ndarray, released: np.ndarray) -> tuple[float, int]:
    """The largest angle (degrees) between the imported quaternions and the released _q,
    the finger swap taken as the same grasp, and how many are over Q_TOL_DEG."""
    if not len(quats):
        return 0.0, 0
    angle = np.degrees(rotation_angle(quats, released, symmetric=True))
    return float(angle.max()), int((angle > Q_TOL_DEG).sum())


def _load(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ReleasedError(f"{path}: missing") from None
    except Exception as err:
        raise ReleasedError(f"{path}: not a numpy array ({err})") from None


def _empty() -> dict[str, np.ndarray]:
    return {
        "contacts": np.zeros((0, 2, 3)), "cos": np.zeros(0), "centres": np.zeros((0, 3)),
        "quats_wxyz": np.zeros((0, 4)), "widths": np.zeros(0),
        "success": np.zeros(0, dtype=bool), "outcome": np.zeros(0, dtype=np.int8),
    }  # fmt: skip


def centre_convention(released: np.ndarray, centres: np.ndarray, z: np.ndarray) -> dict[str, Any]:
    """Which convention a shape's _c follows, told from the data: "15mm" where _c is the
    contacts' centre plus the simulator's 15 mm along Z (GPNet's generator), "none" where it
    is the centre itself (get_contact_cos.py rewrites candidate/_c so, and L2G's evaluator
    compares un-offset predictions with _c as found), "neither" where the median grasp is
    within CENTRE_TOL of neither. centre_error: the largest distance (m) under the
    convention found (NaN for "neither"); centre_medians_mm: both medians."""
    if not len(released):
        return {"centre_offset": None, "centre_error": float("nan")}
    plain = np.linalg.norm(released - centres, axis=1)
    offset = np.linalg.norm(released - Z_OFFSET * z - centres, axis=1)
    medians = [float(np.median(plain)), float(np.median(offset))]
    if min(medians) > CENTRE_TOL:
        found, error = "neither", float("nan")
    elif medians[1] < medians[0]:
        found, error = "15mm", float(offset.max())
    else:
        found, error = "none", float(plain.max())
    return {"centre_offset": found, "centre_error": error,
            "centre_medians_mm": [round(1000.0 * m, 6) for m in medians]}  # fmt: skip


def annotation_folder(root: Path, shape: str) -> Path:
    """Where a shape's contacts, cosines and centres are read: GPNet's corrected
    annotations/candidate_contact_v2/ where it holds the shape's contacts and cosines (its
    training loader, dataset/grasp_dataset.py, reads them there; the release's README says
    the contacts of candidate/ are wrong), else annotations/candidate/ (L2G's loader and
    the evaluator read that). _q and _d are always read from candidate/, as GPNet's."""
    v2 = root / "annotations" / CORRECTED
    if all((v2 / f"{shape}_{s}.npy").is_file() for s in ("contact", "cos")):
        return v2
    return root / "annotations" / "candidate"


def read_grasps(
    root: Path, shape: str, optional: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The suite's grasps file of one shape and what was checked: the folder read
    (`annotation_folder`), the _c convention and its residual (`centre_convention`; None
    and NaN without _c), and the _q check (`quat_check`; None without _q). optional: a
    shape with no annotation file at all gets an empty grasps file (YCB-76 is annotated
    only on its YCB-8 subset; the rest is scored in simulation alone)."""
    cand, folder = root / "annotations" / "candidate", annotation_folder(root, shape)
    contact_path, cos_path = folder / f"{shape}_contact.npy", folder / f"{shape}_cos.npy"
    label_path = root / "annotations" / "simulateResult" / f"{shape}.npy"
    checks: dict[str, Any] = {"folder": folder.name, "centre_offset": None, "q_check": None}
    checks["centre_error"] = float("nan")
    if optional and not any(p.exists() for p in (contact_path, cos_path, label_path)):
        return _empty(), {**checks, "folder": None}
    contacts = _load(contact_path).astype(np.float64)
    cos = _load(cos_path).astype(np.float64).reshape(-1)
    success = _load(label_path).astype(bool).reshape(-1)
    if (
        contacts.ndim != 3
        or contacts.shape[1:] != (2, 3)
        or not (len(contacts) == len(cos) == len(success))
    ):
        raise ReleasedError(
            f"{contact_path}: {contacts.shape} contacts, {cos.shape} cos and "
            f"{success.shape} labels do not describe one list of grasps"
        )
    rotations = authors_frame(contacts, cos)
    quats = matrix_to_quat_wxyz(rotations)
    centres = (contacts[:, 0] + contacts[:, 1]) / 2
    q_path, c_path = cand / f"{shape}_q.npy", folder / f"{shape}_c.npy"
    z = rotations[:, :, 2]
    if q_path.is_file():
        q = _load(q_path).astype(np.float64)
        if q.shape != quats.shape:
            raise ReleasedError(f"{q_path}: shape {q.shape}, expected {quats.shape}")
        checks["q_check"] = quat_check(quats, q)
        z = quat_wxyz_to_matrix(q)[:, :, 2]  # the offset was applied along _q's Z
    if c_path.is_file():
        c = _load(c_path).astype(np.float64)
        if c.shape != centres.shape:
            raise ReleasedError(f"{c_path}: shape {c.shape}, expected {centres.shape}")
        checks.update(centre_convention(c, centres, z))
    arrays = {
        "contacts": contacts,
        "cos": to_suite_cos(contacts, cos),
        "centres": centres,
        "quats_wxyz": quats,
        "widths": np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=1),
        "success": success,
        "outcome": np.where(success, 0, 2).astype(np.int8),  # failures: cause not released
    }
    return arrays, checks


def write_grasps(path: Path, shape: str, grasps: dict[str, np.ndarray]) -> None:
    """One shape's annotations under `path` (the released folder) as the authors' tools read
    them: contacts in `authors_order`, cos relative to that order's authors' X, _q its
    authors' frame, _c the contacts' centre without the 15 mm offset (the authors' evaluator
    compares L2G's un-offset predictions with _c as found), _d the widths; _c,
    _contact and _cos again in candidate_contact_v2/ (GPNet's training loader reads them
    there); the labels in simulateResult/."""
    contacts = authors_order(grasps["contacts"]).reshape(-1, 2, 3)
    cos = to_suite_cos(contacts, np.asarray(grasps["cos"], dtype=np.float64).reshape(-1))
    quats = matrix_to_quat_wxyz(authors_frame(contacts, cos)).reshape(-1, 4)
    cand = path / "annotations" / "candidate"
    for suffix, array in (
        ("c", (contacts[:, 0] + contacts[:, 1]) / 2),
        ("q", quats),
        ("d", np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=1)),
        ("contact", contacts),
        ("cos", cos),
    ):
        _save(cand / f"{shape}_{suffix}.npy", array)
        if suffix in ("c", "contact", "cos"):
            _save(path / "annotations" / CORRECTED / f"{shape}_{suffix}.npy", array)
    _save(path / "annotations" / "simulateResult" / f"{shape}.npy", grasps["success"])


def _save(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".npy") as tmp:
        np.save(tmp, array)
