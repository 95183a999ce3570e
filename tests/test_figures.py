"""The study figures from hand-made metrics: the reductions they plot, valid PNG files, and
which of the paper's Fig. 4 plots the study runs present make."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from l2g.report import figures as F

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


FIG4 = {"ablation.png", "sweep-m.png", "sweep-nn.png", "fractions.png"}


def study_runs(seeds=(0, 1)) -> list[dict]:
    """Every study of the paper's Fig. 4 on the synthetic test set, with the main runs."""
    run = {"test_set": "synthetic-test", "steps": 400}
    out = [metrics(model=m, study="main", seed=s, **run, success=0.4 + 0.02 * s)
           for m in F.FRACTION_MODELS + ("l2g_deco_scratch",) for s in seeds]  # fmt: skip
    for model in F.SWEEP_MODELS:
        out += [metrics(model=model, study="reference", m=100, nn=20, seed=s, **run)
                for s in seeds]  # fmt: skip
        out += [metrics(model=model, study="robustness", m=m, nn=20, success=0.45, **run)
                for m in (50, 200)]  # fmt: skip
        out += [metrics(model=model, study="robustness", m=100, nn=nn, success=0.55, **run)
                for nn in (10, 40)]  # fmt: skip
    out += [metrics(variant=v, study="ablation", m=100, nn=20, seed=s, success=0.3, **run)
            for v in ("fps", "no_sample", "no_proj") for s in seeds]  # fmt: skip
    out += [metrics(model=m, study="fractions", fraction=f, success=f / 2, **run)
            for m in F.FRACTION_MODELS for f in (0.25, 0.5)]  # fmt: skip
    return out


def test_study_figures_draws_each_fig4_plot_from_its_runs(tmp_path: Path, monkeypatch):
    drawn = {}
    sweep, ablation = F.sweep_figure, F.ablation_figure

    def spy_sweep(runs, key, path, ks, *args):
        drawn[Path(path).name] = (runs, args)
        return sweep(runs, key, path, ks, *args)

    def spy_ablation(runs, path, ks, *args):
        drawn[Path(path).name] = (runs, args)
        return ablation(runs, path, ks, *args)

    monkeypatch.setattr(F, "sweep_figure", spy_sweep)
    monkeypatch.setattr(F, "ablation_figure", spy_ablation)
    runs = study_runs()
    external = [{**m, "test_set": "external"} for m in runs]  # studies are read on one set
    paths = F.study_figures(runs + external, tmp_path, KS)
    assert {p.name for p in paths} == FIG4 == {p.name for p in tmp_path.glob("*.png")}
    for path in paths:
        assert read_png(path)[..., :3].std() > 0.01
    fields = {name: [(m["model"], m["study"], m.get("m"), m.get("nn"), m["fraction"])
                     for m in used] for name, (used, _) in drawn.items()}  # fmt: skip
    assert all(m["test_set"] == "synthetic-test" for used, _ in drawn.values() for m in used)
    assert {f[1] for f in fields["ablation.png"]} == {"reference", "ablation"}
    assert {f[0] for f in fields["ablation.png"]} == {"l2g"}
    # the M sweep: each model's reference (m 100) and its M runs, none of the nn runs
    assert sorted({(f[0], f[2]) for f in fields["sweep-m.png"]}) == [
        (model, m) for model in ("l2g", "l2g_deco") for m in (50, 100, 200)
    ]
    assert {f[3] for f in fields["sweep-m.png"]} == {20}
    assert {f[2] for f in fields["sweep-nn.png"]} == {100}
    baselines = drawn["sweep-m.png"][1][-1]
    assert {(m["model"], m["study"]) for m in baselines} == {
        ("gpnet", "main"),
        ("gpnet_deco", "main"),
    }
    # fractions: the four models' study runs and their main runs at 1, not the control
    assert sorted({(f[0], f[4]) for f in fields["fractions.png"]}) == sorted(
        (model, f) for model in F.FRACTION_MODELS for f in (0.25, 0.5, 1.0)
    )


def test_study_figures_skip_the_plots_without_runs(tmp_path: Path):
    runs = study_runs(seeds=(0,))
    assert F.study_figures([m for m in runs if m["study"] == "main"], tmp_path, KS) == []
    no_ablation = [m for m in runs if m["study"] not in ("ablation", "fractions")]
    nn_only = [m for m in no_ablation if m["study"] != "robustness" or m["m"] == 100]
    paths = F.study_figures(nn_only, tmp_path / "a", KS)
    assert [p.name for p in paths] == ["sweep-nn.png"]
    # robustness runs without their reference: no default to sweep from, no plot
    orphans = [m for m in runs if m["study"] in ("main", "robustness")]
    assert F.study_figures(orphans, tmp_path / "b", KS) == []
    fractions = [m for m in runs if m["study"] == "fractions" and m["model"] == "gpnet"]
    assert [p.name for p in F.study_figures(fractions, tmp_path / "c", KS)] == ["fractions.png"]


def test_write_figures_reads_the_main_runs_for_the_curves(tmp_path: Path, monkeypatch):
    from l2g.report import tables as report

    curves = []
    curve = F.success_coverage_figure

    def spy(runs, path, ks, title):
        curves.append(runs)
        return curve(runs, path, ks, title)

    monkeypatch.setattr(F, "success_coverage_figure", spy)
    runs = [m for m in study_runs() if m["model"] != "gpnet"]  # no qualitative figure
    paths = report.write_figures(runs, tmp_path / "data", tmp_path, KS)
    names = {p.name for p in paths}
    assert names == FIG4 | {"success_coverage-synthetic.png"}
    assert {p.name for p in (tmp_path / "figures").glob("*.png")} == names
    assert all(m["study"] == "main" for m in curves[0])
    assert not (tmp_path / "data").exists()  # the qualitative figure needs GPNet's runs
