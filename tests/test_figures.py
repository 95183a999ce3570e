"""The study figures from hand-made metrics: the reductions they plot and valid PNG files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from l2g import figures as F

KS = (10, 30, 50, 100)


def metrics(model="l2g", variant="full", seed=0, fraction=1.0, success=0.5, coverage=0.2, **kw):
    return {
        "model": model,
        "variant": variant,
        "seed": seed,
        "fraction": fraction,
        "sim_success": {str(k): success for k in KS},
        "coverage": {str(k): coverage * k / 100 for k in KS},
        **kw,
    }


def read_png(path: Path) -> np.ndarray:
    import matplotlib.image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return matplotlib.image.imread(path)


def test_series_means_and_spreads_over_seeds():
    runs = [
        metrics(seed=0, m=50, success=0.4),
        metrics(seed=1, m=50, success=0.6),
        metrics(seed=0, m=100, success=0.7),
        metrics(model="l2g_deco", m=100, success=0.9),
        {**metrics(m=200), "sim_success": {"10": None}},  # no grasps at all: left out
    ]
    out = F.series(runs, lambda m: m["model"], lambda m: m["m"], "sim_success", 10)
    assert set(out) == {"l2g", "l2g_deco"}
    (x0, mean0, std0, n0), (x1, mean1, std1, n1) = out["l2g"]
    assert (x0, n0, x1, n1) == (50.0, 2, 100.0, 1)
    assert mean0 == pytest.approx(0.5) and std0 == pytest.approx(0.1) and std1 == 0.0
    assert out["l2g_deco"] == [(100.0, 0.9, 0.0, 1)]


def test_study_figures_are_pngs(tmp_path: Path):
    ablation = [metrics(variant=v, seed=s, success=0.3 + 0.1 * i + 0.02 * s)
                for i, v in enumerate(F.VARIANT_ORDER) for s in (0, 1)]  # fmt: skip
    sweep = [metrics(model=m, m=v, success=v / 1000) for m in ("l2g", "l2g_deco")
             for v in (50, 100, 200)]  # fmt: skip
    fractions = [metrics(model=m, fraction=f, success=f / 2) for m in F.MODEL_ORDER[:4]
                 for f in (0.25, 0.5, 1.0)]  # fmt: skip
    paths = [
        F.ablation_figure(ablation, tmp_path / "ablation.png", KS),
        F.sweep_figure(sweep, "m", tmp_path / "m.png", KS, xlabel="M"),
        F.sweep_figure(fractions, "fraction", tmp_path / "fractions.png", KS),
        F.success_coverage_figure(fractions, tmp_path / "curve.png", KS),
    ]
    for path in paths:
        image = read_png(path)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300
        assert image[..., :3].std() > 0.01  # something is drawn
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_a_failed_figure_keeps_the_file_already_written(tmp_path: Path):
    path = F.sweep_figure([metrics(m=50)], "m", tmp_path / "m.png", KS)
    before = path.read_bytes()
    with pytest.raises(KeyError):
        F.sweep_figure([metrics()], "m", path, KS)  # no "m" in these metrics
    assert path.read_bytes() == before


def test_grasp_colours_follow_the_simulated_outcome():
    colours = F._grasp_colours(np.array([0, 1, -1, 3]), 4)
    assert colours[0][1] > colours[0][0]  # success: green
    assert colours[1][0] > colours[1][1] and colours[3][0] > colours[3][1]  # failures: red
    assert np.allclose(colours[2], colours[2][0])  # not simulated: grey
    assert np.allclose(F._grasp_colours(None, 2), 0.55)


def test_qualitative_figure(tmp_path: Path):
    rng = np.random.default_rng(0)
    cloud = rng.uniform([-0.03, -0.03, 0.0], [0.03, 0.03, 0.1], size=(800, 3))
    pred = {
        "centres": np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.08]]),
        "quaternions_wxyz": np.array([[1.0, 0, 0, 0], [0.7071, 0.7071, 0, 0]]),
        "widths": np.array([0.06, 0.06]),
        "sim_outcome": np.array([0, 2], dtype=np.int8),
    }
    rows = [
        {"name": "box/view_0", "points": cloud, "predictions": {"l2g": pred, "gpnet": pred}},
        {"name": "can/view_0", "points": cloud, "predictions": {"l2g": pred}},
    ]
    image = read_png(F.qualitative_figure(rows, ["gpnet", "l2g"], tmp_path / "q.png", KS))
    assert image.shape[1] > image.shape[0]  # 8 panels wide, 2 high
