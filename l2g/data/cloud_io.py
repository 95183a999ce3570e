"""Reading a user's own point cloud for the grasp planner (`l2g-exp predict CLOUD`), and
finding the table frame for a cloud given in a camera frame.

All coordinates are in metres. The planner expects what the training data holds: the object's
points in a table frame, with the table at z = 0 and the object centred near x, y = 0;
`table_frame_from_camera` brings a depth camera's cloud into that frame.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np


class CloudError(ValueError):
    """A cloud file (or array) that cannot be used; the message names it and the problem."""


SUFFIXES = (".ply", ".pcd", ".npy", ".xyz")

# Points at most this high above the fitted table plane (m) count as the table.
OBJECT_MIN_HEIGHT = 0.002
# At most this many points score each RANSAC hypothesis; the winner is refined on all.
RANSAC_SCORE_POINTS = 5000

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_PCD_KEYS = (
    "VERSION",
    "FIELDS",
    "SIZE",
    "TYPE",
    "COUNT",
    "WIDTH",
    "HEIGHT",
    "VIEWPOINT",
    "POINTS",
    "DATA",
)


def read_cloud(path: str | Path, min_points: int = 1) -> np.ndarray:
    """Read a point cloud file: PLY, PCD, NPY or XYZ, chosen by the suffix.

    Returns points: (P, 3) float64, in the file's units (metres expected). Raises CloudError,
    naming the file, for an unknown suffix, a missing or unparsable file, non-finite values or
    fewer than `min_points` points.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    readers = {".ply": _read_ply, ".pcd": _read_pcd, ".npy": _read_npy, ".xyz": _read_xyz}
    if suffix not in readers:
        raise CloudError(
            f"{path}: unknown point cloud suffix {suffix or '(none)'!r}; "
            f"expected one of {', '.join(SUFFIXES)}"
        )
    if not path.exists():
        raise CloudError(f"{path}: file not found")
    if not path.is_file():
        raise CloudError(f"{path}: not a regular file")
    try:
        points = readers[suffix](path)
    except OSError as exc:
        raise CloudError(f"{path}: cannot read the file: {exc.strerror or exc}") from exc
    return check_cloud(points, source=str(path), min_points=min_points)


def check_cloud(points: np.ndarray, source: str, min_points: int = 1) -> np.ndarray:
    """Check that `points` is a usable cloud and return it as (P, 3) float64.

    points: (P, 3) numbers. Raises CloudError, naming `source`, for another shape or dtype,
    NaN or infinite values, or fewer than `min_points` points.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudError(f"{source}: points have shape {points.shape}, expected (P, 3)")
    if points.dtype.kind not in "iuf":
        raise CloudError(f"{source}: points are of type {points.dtype}, expected numbers")
    points = points.astype(np.float64)
    bad = int(np.count_nonzero(~np.isfinite(points).all(axis=1)))
    if bad:
        raise CloudError(
            f"{source}: {bad} of {len(points)} points have NaN or infinite coordinates; "
            "drop them (e.g. points[np.isfinite(points).all(axis=1)]) and save the cloud again"
        )
    if len(points) < min_points:
        raise CloudError(
            f"{source}: the cloud has {len(points)} points, needs at least {min_points}"
        )
    return points


def check_surface(
    points: np.ndarray, source: str, min_points: int = 32, min_spread: float = 0.002
) -> None:
    """Raise CloudError, naming `source`, for a cloud with no surface to grasp: fewer than
    `min_points` distinct points (to the micrometre), or points on a line (their spread
    across the line, the second principal axis's standard deviation, under `min_spread` m).
    A flat cloud (a thin object seen face on) passes."""
    distinct = np.unique(np.round(points, 6), axis=0)
    if len(distinct) < min_points:
        raise CloudError(
            f"{source}: only {len(distinct)} distinct points of {len(points)}, needs at least "
            f"{min_points}: a cloud of repeated points has no surface to grasp"
        )
    spread = np.linalg.svd(distinct - distinct.mean(axis=0), compute_uv=False)
    spread = spread / np.sqrt(len(distinct))
    if spread[1] < min_spread:
        raise CloudError(
            f"{source}: the points lie on a line ({1000 * spread[1]:.2f} mm across it, needs "
            f"{1000 * min_spread:.0f}): no surface to grasp"
        )


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply the homogeneous transform T: (4, 4) to points: (P, 3); returns (P, 3)."""
    return points @ T[:3, :3].T + T[:3, 3]


def table_frame_from_camera(
    points: np.ndarray,
    seed: int = 0,
    distance: float = 0.005,
    iterations: int = 500,
    min_table_share: float = 0.05,
    source: str = "<cloud>",
) -> tuple[np.ndarray, np.ndarray]:
    """Find the table under an object in a camera-frame cloud and express the object in it.

    points: (P, 3) in a camera frame (any axis convention; the camera centre is the origin),
    metres. The table is the dominant plane, found by RANSAC over `iterations` 3-point
    hypotheses (seeded by `seed`) with inlier distance `distance` (m), then refined by a
    least-squares fit to its inliers. Its normal is oriented towards the camera. The table
    frame has z = height above the plane, its origin below the object points' centroid, x
    along the camera's x axis projected onto the plane (its y axis where x is nearly normal
    to the plane) and y = z cross x.

    Returns (object points in the table frame: (Q, 3), the points more than 2 mm above the
    table; camera_to_table: (4, 4), with p_table = T[:3, :3] @ p_cam + T[:3, 3]). Raises
    CloudError, naming `source`, for fewer than 3 points, no plane holding `min_table_share`
    of the points, or nothing above the table.
    """
    points = check_cloud(points, source=source, min_points=3)
    rng = np.random.default_rng(seed)
    normal, offset, votes = _ransac_plane(points, rng, distance, iterations)
    if votes < 0:
        raise CloudError(f"{source}: no table plane found: all sampled points lie on one line")
    inliers = np.abs(points @ normal - offset) <= distance
    normal, offset = _fit_plane(points[inliers])
    inliers = np.abs(points @ normal - offset) <= distance
    share = np.count_nonzero(inliers) / len(points)
    if share < min_table_share:
        raise CloudError(
            f"{source}: no table plane found: the best plane holds {share:.1%} of the points, "
            f"less than min_table_share = {min_table_share:.1%}"
        )
    if offset > 0:  # the camera (origin) has height -offset; put it on the positive side
        normal, offset = -normal, -offset
    above = points @ normal - offset > OBJECT_MIN_HEIGHT
    if not above.any():
        raise CloudError(
            f"{source}: nothing on the table: no point is more than "
            f"{OBJECT_MIN_HEIGHT * 1000:.0f} mm above the table plane"
        )
    objects = points[above]
    centroid = objects.mean(axis=0)
    origin = centroid - (centroid @ normal - offset) * normal
    x_axis = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    if np.linalg.norm(x_axis) < 0.1:
        x_axis = np.array([0.0, 1.0, 0.0]) - normal[1] * normal
    x_axis /= np.linalg.norm(x_axis)
    rotation = np.stack([x_axis, np.cross(normal, x_axis), normal])
    camera_to_table = np.eye(4)
    camera_to_table[:3, :3] = rotation
    camera_to_table[:3, 3] = -rotation @ origin
    return transform_points(camera_to_table, objects), camera_to_table


def _ransac_plane(
    points: np.ndarray, rng: np.random.Generator, distance: float, iterations: int
) -> tuple[np.ndarray, float, int]:
    """The plane of the 3-point hypothesis with the most inliers within `distance` (m) among
    a subsample of points: (P, 3); all hypotheses are scored at once.

    Returns (unit normal: (3,), offset: m, the plane being {p : normal @ p = offset}, its
    inlier count in the subsample, -1 when every sampled triple was collinear)."""
    scored = points
    if len(points) > RANSAC_SCORE_POINTS:
        scored = points[rng.choice(len(points), RANSAC_SCORE_POINTS, replace=False)]
    a, b, c = points[rng.integers(0, len(points), size=(3, iterations))]
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    valid = lengths > 1e-12
    normals[valid] /= lengths[valid, None]
    offsets = np.einsum("hk,hk->h", normals, a)
    counts = (np.abs(scored @ normals.T - offsets) <= distance).sum(axis=0)
    counts[~valid] = -1  # coincident or collinear samples define no plane
    best = int(np.argmax(counts))
    return normals[best], float(offsets[best]), int(counts[best])


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points: (N, 3), N >= 3: (unit normal: (3,), offset: m)."""
    centroid = points.mean(axis=0)
    normal = np.linalg.svd(points - centroid, full_matrices=False)[2][-1]
    return normal, float(normal @ centroid)


def _read_ply(path: Path) -> np.ndarray:
    """x, y, z of the vertex element of an ASCII or binary PLY file: (P, 3)."""
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise CloudError(f"{path}: not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise CloudError(f"{path}: PLY header has no 'end_header' line")
    newline = data.find(b"\n", end)
    body_start = len(data) if newline < 0 else newline + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()[1:]
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for number, line in enumerate(header, start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = _PLY_FORMATS[words[1]]
            elif words[0] == "element":
                elements.append((words[1], _count(words[2]), []))
            elif words[0] == "property" and elements:
                kind = "list" if words[1] == "list" else _PLY_TYPES[words[1]]
                elements[-1][2].append((words[-1], kind))
            else:
                raise ValueError
        except (KeyError, IndexError, ValueError):
            raise CloudError(
                f"{path}: bad PLY header line {number}: {line.strip()[:60]!r}"
            ) from None
    if fmt is None:
        raise CloudError(f"{path}: PLY header has no 'format' line")
    names = [name for name, _, _ in elements]
    if "vertex" not in names:
        raise CloudError(f"{path}: PLY file has no vertex element (elements: {names})")
    vertex = names.index("vertex")
    before = elements[:vertex]
    _, count, props = elements[vertex]
    for name, _, element_props in elements[: vertex + 1]:
        if any(kind == "list" for _, kind in element_props):
            raise CloudError(
                f"{path}: PLY element {name!r} has a list property; list properties are only "
                "supported in elements after the vertex element (re-save the file with the "
                "vertices first)"
            )
    columns = _xyz_columns(path, [name for name, _ in props], "PLY vertex properties")
    if fmt == "":
        tokens = data[body_start:].split()
        skip = sum(n * len(p) for _, n, p in before)
        needed = count * len(props)
        if len(tokens) - skip < needed:
            raise CloudError(
                f"{path}: PLY data is truncated: the header promises {count} vertices "
                f"({needed} values) but only {max(len(tokens) - skip, 0)} values follow"
            )
        values = _parse_numbers(path, tokens[skip : skip + needed], "PLY vertex data")
        return values.reshape(count, len(props))[:, columns]
    start = body_start + sum(n * _ply_row(fmt, p).itemsize for _, n, p in before)
    return _binary_columns(path, data, start, count, _ply_row(fmt, props), columns, "PLY")


def _ply_row(fmt: str, props: list[tuple[str, str]]) -> np.dtype:
    """The binary row type of fixed-size PLY properties (name, type code), byte order `fmt`."""
    return np.dtype([(f"p{i}", fmt + kind) for i, (_, kind) in enumerate(props)])


def _read_pcd(path: Path) -> np.ndarray:
    """x, y, z fields of a PCL PCD file with DATA ascii or binary: (P, 3)."""
    data = path.read_bytes()
    header: dict[str, list[str]] = {}
    position = 0
    number = 0
    while "DATA" not in header:
        if position >= len(data):
            raise CloudError(f"{path}: PCD header has no DATA line")
        line_end = data.find(b"\n", position)
        line_end = len(data) if line_end < 0 else line_end
        line = data[position:line_end].decode("ascii", errors="replace").strip()
        position, number = line_end + 1, number + 1
        if not line or line.startswith("#"):
            continue
        words = line.split()
        if words[0].upper() not in _PCD_KEYS:
            shown = repr(line[:60]) if line.isprintable() else "not text"
            raise CloudError(
                f"{path}: not a PCD header: line {number} ({shown}) does not start with one of "
                f"{', '.join(_PCD_KEYS)}"
            )
        header[words[0].upper()] = words[1:]
    fields = header.get("FIELDS", [])
    sizes = header.get("SIZE", [])
    types = header.get("TYPE", [])
    counts = header.get("COUNT", ["1"] * len(fields))
    if not fields or not len(fields) == len(sizes) == len(types) == len(counts):
        raise CloudError(
            f"{path}: PCD header needs FIELDS, SIZE, TYPE (and COUNT) with one entry per "
            f"field; got {len(fields)} fields, {len(sizes)} sizes, {len(types)} types, "
            f"{len(counts)} counts"
        )
    try:
        counts_int = [_count(c, minimum=1) for c in counts]
        kinds = [_pcd_type(t, int(s)) for t, s in zip(types, sizes, strict=True)]
        if "POINTS" in header:
            n_points = _count(header["POINTS"][0])
        else:
            n_points = _count(header["WIDTH"][0]) * _count(header["HEIGHT"][0])
    except (KeyError, IndexError, ValueError):
        raise CloudError(
            f"{path}: bad PCD header: SIZE/TYPE/COUNT/POINTS (or WIDTH and HEIGHT) are not valid"
        ) from None
    columns = _xyz_columns(path, fields, "PCD fields")
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    if mode == "binary_compressed":
        raise CloudError(
            f"{path}: PCD DATA binary_compressed is not supported; re-save the cloud as binary "
            "or ascii (e.g. with pcl_convert_pcd_ascii_binary)"
        )
    if mode == "ascii":
        starts = np.concatenate([[0], np.cumsum(counts_int)[:-1]])
        width = sum(counts_int)
        tokens = data[position:].split()
        if len(tokens) < n_points * width:
            raise CloudError(
                f"{path}: PCD data is truncated: the header promises {n_points} points "
                f"({n_points * width} values) but only {len(tokens)} values follow"
            )
        values = _parse_numbers(path, tokens[: n_points * width], "PCD data")
        return values.reshape(n_points, width)[:, starts[columns]]
    if mode != "binary":
        raise CloudError(f"{path}: unknown PCD DATA type {mode!r}; expected ascii or binary")
    row = np.dtype(
        [
            (f"f{i}", "<" + kind, (c,))
            for i, (kind, c) in enumerate(zip(kinds, counts_int, strict=True))
        ]
    )
    return _binary_columns(path, data, position, n_points, row, columns, "PCD")


def _read_npy(path: Path) -> np.ndarray:
    """The (P, 3) array of a .npy file (no pickled objects)."""
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, EOFError) as exc:
        reason = "it is not a .npy file or holds pickled objects" if "pickle" in str(exc) else exc
        raise CloudError(f"{path}: not a readable .npy array of numbers ({reason})") from None


def _read_xyz(path: Path) -> np.ndarray:
    """The first three columns of a text file with one point per line: (P, 3)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CloudError(f"{path}: not a text file (it is not valid UTF-8)") from None
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:  # fewer than three words fail to unpack, a non-number fails float()
            x, y, z = (float(w) for w in re.split(r"[\s,]+", line)[:3])
        except ValueError:
            raise CloudError(
                f"{path}: line {number} does not start with three numbers x y z: {line[:60]!r}"
            ) from None
        rows.append((x, y, z))
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def _xyz_columns(path: Path, names: list[str], what: str) -> list[int]:
    """The indices of x, y and z in `names`."""
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise CloudError(f"{path}: {what} {names} lack {', '.join(missing)}")
    return [names.index(axis) for axis in "xyz"]


def _count(word: str, minimum: int = 0) -> int:
    """A header's count; ValueError unless it is an integer of at least `minimum`."""
    value = int(word)
    if value < minimum:
        raise ValueError(f"{value} < {minimum}")
    return value


def _pcd_type(kind: str, size: int) -> str:
    """The numpy type code of a PCD TYPE (I, U or F) and SIZE (bytes)."""
    code = {"I": "i", "U": "u", "F": "f"}[kind.upper()] + str(size)
    if code not in ("i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f4", "f8"):
        raise ValueError(code)
    return code


def _parse_numbers(path: Path, tokens: list[bytes], what: str) -> np.ndarray:
    """Text tokens as float64 numbers: (N,)."""
    try:
        return np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError as exc:
        raise CloudError(f"{path}: {what} holds a value that is not a number ({exc})") from None


def _binary_columns(
    path: Path, data: bytes, start: int, count: int, row: np.dtype, columns: list[int], fmt: str
) -> np.ndarray:
    """Columns x, y, z (field indices `columns`) of `count` binary rows of type `row` that
    begin at byte `start` of `data`: (count, 3)."""
    needed = count * row.itemsize
    if len(data) - start < needed:
        raise CloudError(
            f"{path}: {fmt} data is truncated: the header promises {count} points "
            f"({needed} bytes) but only {max(len(data) - start, 0)} bytes follow"
        )
    table = np.frombuffer(data, dtype=row, count=count, offset=start)
    return np.stack([table[row.names[i]].reshape(count, -1)[:, 0] for i in columns], axis=1)
