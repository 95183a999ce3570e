"""The studies' runs (l2g.studies.runs): keys, their configs and schedules, the per-view
precomputation cache and the DVC stages that run them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import l2g.training.examples as EX
import l2g.training.precompute as PC
import l2g.training.train as T
from l2g.config import Config, ConfigError
from l2g.params import check_studies, load_config
from l2g.studies.runs import annealed, main_fields, parse_key, study_runs
from tests.test_train import tiny_config, tiny_data  # noqa: F401 (fixture)

ROOT = Path(__file__).resolve().parents[1]


def test_keys_name_the_study_and_what_differs():
    assert parse_key("l2g.fps") == parse_key("l2g.fps")
    cases = {
        "l2g.ref": ("reference", "l2g", "full", None, None, 1.0),
        "l2g.no_sample": ("ablation", "l2g", "no_sample", None, None, 1.0),
        "l2g_deco.m50": ("robustness", "l2g_deco", "full", 50, None, 1.0),
        "l2g.nn40": ("robustness", "l2g", "full", None, 40, 1.0),
        "gpnet_deco.f0.25": ("fractions", "gpnet_deco", "full", None, None, 0.25),
    }
    for key, want in cases.items():
        run = parse_key(key)
        assert (run.study, run.model, run.variant, run.m, run.nn, run.fraction) == want, key
        assert run.name(3) == f"{key}-3"
    for bad in ("l2g", "l2g.m", "l2g.mx", "pointnet.fps", "gpnet.fps", "gpnet.m50", "l2g.f1.2.3"):
        with pytest.raises(ConfigError):
            parse_key(bad)


def test_every_study_run_of_the_default_profile():
    cfg = load_config(ROOT / "params.yaml")
    keys = [r.key for r in study_runs(cfg)]
    s = cfg.studies
    assert (
        len(keys)
        == len(set(keys))
        == (
            len(s.models) * (1 + len(s.m) + len(s.nn))
            + len(s.ablation)
            + len(s.fraction_models) * len(s.fractions)
        )
    )
    assert {"l2g.ref", "l2g.fps", "l2g_deco.nn20", "l2g.m25", "gpnet.f0.25"} <= set(keys)


def test_run_configs_change_only_what_the_study_varies():
    cfg = load_config(ROOT / "params.yaml")
    base_l2g, base_train = cfg.model.l2g, cfg.train

    fps = parse_key("l2g.fps").config(cfg)
    assert fps.model.l2g == dataclasses.replace(base_l2g, variant="fps")
    assert fps.train == annealed(base_train, cfg.studies.steps)
    assert parse_key("l2g.ref").config(cfg).train == fps.train
    assert parse_key("l2g.ref").config(cfg).model == cfg.model

    m = parse_key("l2g_deco.m100").config(cfg)
    assert m.model.l2g == dataclasses.replace(base_l2g, m=100) and m.model.deco == cfg.model.deco

    quarter = parse_key("gpnet.f0.25").config(cfg)
    t = quarter.train
    assert (t.fraction, t.data_seed) == (0.25, cfg.studies.data_seed)
    # a quarter of 800 steps, raised to the studies' floor of 300
    assert t.steps == max(round(0.25 * base_train.steps), cfg.studies.steps) == 300
    assert t == dataclasses.replace(
        annealed(base_train, t.steps), fraction=0.25, data_seed=cfg.studies.data_seed
    )
    assert parse_key("gpnet.f0.5").config(cfg).train.steps == round(0.5 * base_train.steps)
    assert (t.lr, t.batch_size) == (base_train.lr, base_train.batch_size)
    fields = parse_key("gpnet.f0.25").fields(cfg)
    assert fields["study"] == "fractions" and fields["steps"] == t.steps
    assert main_fields(cfg) == {"study": "main", "variant": "full", "m": base_l2g.m,
                                "nn": base_l2g.nn, "fraction": 1.0,
                                "steps": base_train.steps}  # fmt: skip


def test_profiles_keep_the_studies_within_the_main_runs():
    for profile in ("smoke", "cpu-full", "paper"):
        cfg = load_config(ROOT / "params.yaml", profile)
        assert cfg.studies.steps <= cfg.train.steps
    cfg = Config()
    with pytest.raises(ConfigError, match="must be <= train.steps"):
        check_studies(
            dataclasses.replace(cfg, studies=dataclasses.replace(cfg.studies, steps=10**6))
        )
    with pytest.raises(ConfigError, match="have no main run"):
        check_studies(
            dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, models=("gpnet",)))
        )


def test_a_shorter_run_anneals_within_its_own_steps():
    train = Config().train
    train = dataclasses.replace(
        train, steps=800, lr_halve_every=160, t_lr=0.01, checkpoint_every=200
    )
    assert annealed(train, 800) == train
    short = annealed(train, 300)
    assert (short.steps, short.lr_halve_every, short.checkpoint_every) == (300, 60, 75)
    assert short.t_lr == pytest.approx(0.01 * 800 / 300)  # sigma at its floor at the same share

    def final_lr(t) -> float:  # the training loop's schedule at the last step
        return t.lr * 0.5 ** ((t.steps - 1) // t.lr_halve_every)

    assert final_lr(short) == final_lr(train) == train.lr / 16  # annealed as the main run
    assert final_lr(dataclasses.replace(train, steps=300)) == train.lr / 2  # was: mid-schedule
    assert (short.lr, short.batch_size, short.weight_decay) == (train.lr, train.batch_size,
                                                                train.weight_decay)  # fmt: skip


def test_fraction_steps_have_the_studies_floor_and_the_main_runs_ceiling():
    cfg = Config()
    cfg = dataclasses.replace(
        cfg,
        train=dataclasses.replace(cfg.train, steps=800),
        studies=dataclasses.replace(cfg.studies, steps=300),
    )
    steps = {f: parse_key(f"l2g.f{f}").steps(cfg) for f in (0.1, 0.25, 0.5, 0.9)}
    assert steps == {0.1: 300, 0.25: 300, 0.5: 400, 0.9: 720}
    assert parse_key("l2g.fps").steps(cfg) == parse_key("l2g.ref").steps(cfg) == 300


def test_fraction_runs_train_on_the_subset(tiny_data: Path, tmp_path: Path):  # noqa: F811
    cfg = tiny_config(steps=2, fraction=0.5)
    result = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "half", progress=False)
    assert result.report["train_objects"] == 2 and result.report["fraction"] == 0.5


def test_precomputation_cache_reuses_views_and_recomputes_changed_ones(tmp_path: Path):
    rng = np.random.default_rng(0)

    def example(obj: str, view: int) -> EX.ViewExample:
        empty = np.zeros((0, 3), np.float32)
        return EX.ViewExample(obj, view, rng.random((64, 3), dtype=np.float32), empty, empty,
                             empty, np.zeros(0, np.float32), empty, empty,
                             np.zeros(0, np.float32), np.zeros(0, bool),
                             np.zeros(0, np.int64))  # fmt: skip

    calls: list[int] = []

    def compute(todo):
        calls.append(len(todo))
        for ex in todo:
            ex.encoded = (torch.from_numpy(ex.cloud).sum(0, keepdim=True), torch.zeros(1))

    examples = [example("a", 0), example("a", 1), example("b", 0)]
    assert PC.cached(examples, "encoded", tmp_path, {"k": 1}, compute) == 3
    want = [ex.encoded[0].clone() for ex in examples]
    fresh = [dataclasses.replace(ex, encoded=None) for ex in examples]
    assert PC.cached(fresh[1:], "encoded", tmp_path, {"k": 1}, compute) == 0  # a subset: found
    assert all(torch.equal(ex.encoded[0], w) for ex, w in zip(fresh[1:], want[1:], strict=True))
    changed = dataclasses.replace(examples[0], cloud=examples[0].cloud + 1, encoded=None)
    assert PC.cached([changed], "encoded", tmp_path, {"k": 1}, compute) == 1
    assert PC.cached([dataclasses.replace(examples[0], encoded=None)], "encoded", tmp_path,
                    {"k": 2}, compute) == 1  # other settings: another file  # fmt: skip
    assert calls == [3, 1, 1]
    (next(tmp_path.glob("encoded-*.pt"))).write_bytes(b"broken")  # unreadable: recomputed
    assert PC.cached(fresh, "encoded", tmp_path, {"k": 1}, compute) in (3, 0)


def test_cached_training_equals_uncached(tiny_data: Path, tmp_path: Path):  # noqa: F811
    cfg = tiny_config(steps=2)
    plain = T.train(cfg, "gpnet", 0, tiny_data, tmp_path / "a", progress=False)
    cache = tmp_path / "cache"
    first = T.train(cfg, "gpnet", 0, tiny_data, tmp_path / "b", progress=False, cache=cache)
    second = T.train(cfg, "gpnet", 0, tiny_data, tmp_path / "c", progress=False, cache=cache)
    assert sorted(p.name.split("-")[0] for p in cache.iterdir()) == ["gpnet", "indices"]
    for run in (first, second):
        assert [r["loss"] for r in run.history] == [r["loss"] for r in plain.history]


def test_dvc_study_stages_name_every_key_that_shapes_a_run():
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    per_run = {f.name for f in dataclasses.fields(T.TrainConfig)} - {
        "models",
        "deco_models",
        "seeds",
    }
    for name in ("reference", "ablation", "robustness_m", "robustness_nn", "fractions"):
        params = set(stages[name]["params"])
        assert {f"train.{k}" for k in per_run} <= params, name
        assert {"model.l2g", "model.gpnet", "model.deco", "evaluate"} <= params, name
        assert "cmd" in stages[name] and "stages/study.py" in stages[name]["cmd"]
        assert "studies.steps" in params, name  # the runs' length, the fractions' floor
    assert "studies.data_seed" in stages["fractions"]["params"]
