"""The benchmark commands print the figures their targets are checked by."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from l2g.bench import bench_sim
from l2g.cli import app

SIM_KEYS = {
    "trials_per_s_per_core": float,
    "trials_per_s_all_workers": float,
    "workers": int,
    "ms_per_full_trial": float,
    "ms_per_start_collision": float,
    "agreement_fast_vs_faithful": float,
    "agreement_reaching_close": float,
}


def test_bench_sim_reports_every_figure():
    result = bench_sim(workers=1, candidates=45, sample_size=30, categories=("cuboid", "mug"))
    for key, kind in SIM_KEYS.items():
        assert isinstance(result[key], kind), key
    assert result["trials"] >= 90
    assert 0.0 <= result["agreement_fast_vs_faithful"] <= 1.0
    assert result["trials_per_s_per_core"] > 0


def test_bench_render_json():
    out = CliRunner().invoke(
        app, ["bench", "render", "--json", "--views", "2", "--width", "160", "--height", "120"]
    )
    assert out.exit_code == 0, out.output
    result = json.loads(out.stdout)
    assert isinstance(result["ms_per_view"], float) and result["ms_per_view"] > 0
    assert result["views"] == 16
