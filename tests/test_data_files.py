"""A set's per-object files are checked as they are read (l2g.data.dataset.check_layout): a
grasps or views file whose arrays disagree in length, kind or finiteness is a one-line
DatasetError naming the file, never an IndexError deep in a stage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from l2g.data.dataset import DatasetError, read_npz


def grasps(n: int = 5) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "contacts": rng.normal(size=(n, 2, 3)),
        "cos": rng.uniform(-1, 1, n),
        "centres": rng.normal(size=(n, 3)),
        "quats_wxyz": rng.normal(size=(n, 4)),
        "widths": rng.uniform(0, 0.08, n),
        "success": rng.uniform(size=n) > 0.5,
        "outcome": rng.integers(0, 6, n).astype(np.int8),
    }


def views() -> dict[str, np.ndarray]:
    return {
        "points": np.zeros((7, 3), np.float32),
        "offsets": np.array([0, 3, 7]),
        "camera_poses": np.tile(np.eye(4), (2, 1, 1)),
        "K": np.eye(3),
        "image_size": np.array([160, 120]),
    }


def write(tmp_path: Path, folder: str, arrays: dict[str, np.ndarray]) -> Path:
    path = tmp_path / folder / "obj.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("folder, arrays", [("grasps", grasps()), ("views", views())])
def test_a_well_formed_file_reads(tmp_path: Path, folder: str, arrays: dict) -> None:
    out = read_npz(write(tmp_path, folder, arrays))
    assert all(np.array_equal(out[k], v) for k, v in arrays.items())


def test_an_empty_grasps_file_reads(tmp_path: Path) -> None:
    assert len(read_npz(write(tmp_path, "grasps", grasps(0)))["success"]) == 0


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(success=a["success"][:-2]), "success has 3 rows"),
        (lambda a: a.update(cos=np.full(5, np.nan)), "cos holds NaN"),
        (
            lambda a: a.update(success=a["success"].astype(float)),
            "success is float64 [5], expected booleans (G)",
        ),
        (
            lambda a: a.update(contacts=a["contacts"][:, :1]),
            "contacts is [5, 1, 3], expected (G, 2, 3)",
        ),
        (lambda a: a.update(outcome=a["outcome"].astype(np.float32)), "outcome is float32 [5]"),
    ],
)
def test_a_malformed_grasps_file_is_named(tmp_path: Path, change, message: str) -> None:
    arrays = grasps()
    change(arrays)
    path = write(tmp_path, "grasps", arrays)
    with pytest.raises(DatasetError, match=r"obj\.npz: ") as err:
        read_npz(path)
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(offsets=np.array([0, 3, 9])), "offsets do not cut its 7 points"),
        (lambda a: a.update(offsets=np.array([0, 2, 5, 7])), "camera_poses has 2 rows"),
        (lambda a: a.update(offsets=np.array([0, 5, 3])), "offsets do not cut"),
        (lambda a: a.update(points=np.full((7, 3), np.inf, np.float32)), "points holds NaN"),
        (lambda a: a.update(K=np.eye(4)), r"K is \[4, 4\]"),
    ],
)
def test_a_malformed_views_file_is_named(tmp_path: Path, change, message: str) -> None:
    arrays = views()
    change(arrays)
    with pytest.raises(DatasetError, match=message):
        read_npz(write(tmp_path, "views", arrays))


def test_files_outside_a_set_folder_are_not_checked(tmp_path: Path) -> None:
    """A cache or an evaluation's npz holds other arrays; only grasps/ and views/ are sets'."""
    arrays = grasps()
    arrays["success"] = arrays["success"][:-1]
    assert len(read_npz(write(tmp_path, "eval", arrays))["success"]) == 4


def test_a_truncated_stage_report_is_named(tmp_path: Path) -> None:
    """The data report reads each data stage's report; a truncated one names its file."""
    from l2g.pipeline.common import _read_report

    path = tmp_path / "objects-synthetic.json"
    assert _read_report(path) == {}
    path.write_text('{"objects": 3, "categ')
    with pytest.raises(DatasetError, match=r"objects-synthetic\.json: not valid JSON"):
        _read_report(path)
    path.write_text("[1, 2]")
    with pytest.raises(DatasetError, match="not a stage report"):
        _read_report(path)


@pytest.mark.parametrize("stage", ["render", "annotate"])
def test_render_and_annotate_refuse_a_released_set(tmp_path: Path, stage: str) -> None:
    """Their views and grasps are the authors' files: nothing is overwritten or pruned."""
    from l2g.config import AnnotateConfig, RenderConfig
    from l2g.data.dataset import DataSet
    from l2g.pipeline.data import annotate_set, render_set

    ds = DataSet(tmp_path / "ycb")
    ds.write_manifest({"set": "ycb", "kind": "released", "config": {}, "objects": [{"id": "a"}]})
    arrays = views()
    path = write(tmp_path / "ycb", "views", arrays)
    run = render_set if stage == "render" else annotate_set
    cfg = RenderConfig() if stage == "render" else AnnotateConfig()
    with pytest.raises(DatasetError, match="imported from the released layout"):
        run(cfg, ds.root, workers=1, progress=False)
    assert np.array_equal(read_npz(path)["points"], arrays["points"])


def test_a_stage_answers_a_malformed_data_file_with_one_line(tmp_path: Path, capsys) -> None:
    """The DVC stages' entry points (l2g.params.one_line_errors) treat the errors a user can
    act on (l2g.errors.USER_ERRORS) as the CLI does: `error: ...`, exit 2, no traceback."""
    from l2g.params import one_line_errors

    arrays = grasps()
    arrays["success"] = arrays["success"][:-1]
    path = write(tmp_path, "grasps", arrays)
    with pytest.raises(SystemExit) as stopped:
        one_line_errors(lambda: read_npz(path))()
    err = capsys.readouterr().err
    assert stopped.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1
    assert "obj.npz: success has 4 rows" in err
    with pytest.raises(ZeroDivisionError):  # a bug stays a traceback
        one_line_errors(lambda: 1 / 0)()
