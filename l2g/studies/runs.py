"""The paper's studies (its Fig. 4) as runs of the one training loop and evaluation.

A study run is named by a key `<model>.<setting>` (the run folder, metrics and MLflow names
add `-<seed>`):
- `l2g.fps`, `l2g.no_sample`, `l2g.no_proj`: the sampling ablation (study "ablation"), L2G's
  network with that variant (l2g.models.l2g_net.VARIANTS), trained for studies.steps;
- `l2g.m25`, `l2g_deco.nn20`: robustness to M and nn (study "robustness"), one of the two
  changed from the profile's value, studies.steps;
- `l2g.ref`: the reference of the ablation and the sweeps (study "reference"): the main
  run's model and settings trained for studies.steps like them;
- `gpnet.f0.25`: sample complexity (study "fractions"), trained on that share of each
  category's training objects (`l2g.data.dataset.fraction_subset`, drawn from studies.data_seed)
  for fraction x train.steps steps but at least studies.steps (`StudyRun.steps`).
Every study run keeps the main runs' schedule in proportion to its own length (`annealed`):
the lr halved as many times, the temperature at its floor after the same share of the run,
so a shorter run ends annealed instead of stopping mid-schedule. The fraction 1 point of the
fractions study is the main run.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

from l2g.config import MODELS, Config, ConfigError, TrainConfig

STUDIES = ("main", "reference", "ablation", "robustness", "fractions")
_KEY = re.compile(
    r"^(?P<model>[a-z0-9_]+)\.(?P<setting>ref|no_sample|fps|no_proj|m\d+|nn\d+|f[0-9.]+)$"
)


@dataclass(frozen=True)
class StudyRun:
    """One run of a study: which model, what differs from its main run, and for how long."""

    key: str
    study: str
    model: str
    variant: str = "full"
    m: int | None = None  # None: the profile's
    nn: int | None = None
    fraction: float = 1.0

    def name(self, seed: int) -> str:
        return f"{self.key}-{seed}"

    def steps(self, config: Config) -> int:
        """Its optimiser steps: studies.steps, or for the fractions study fraction x
        train.steps with studies.steps as a floor (never above train.steps).

        The floor is a stated deviation from equal epochs (the authors train every fraction
        for 500 epochs): at this budget a quarter of the main run's steps ends before the
        models have learned anything, so the study measured the budget, not the data. The
        floor is the studies' budget, which the sampling ablation is run at."""
        if self.study == "fractions":
            steps = max(scaled(config.train.steps, self.fraction), config.studies.steps)
            return min(steps, config.train.steps)
        return config.studies.steps

    def config(self, config: Config) -> Config:
        """The profile's config with this run's model and training changes."""
        l2g = config.model.l2g
        l2g = dataclasses.replace(
            l2g, variant=self.variant, m=self.m or l2g.m, nn=self.nn or l2g.nn
        )
        train = annealed(config.train, self.steps(config))
        if self.study == "fractions":
            train = dataclasses.replace(
                train, fraction=self.fraction, data_seed=config.studies.data_seed
            )
        model = dataclasses.replace(config.model, l2g=l2g)
        # the derived run's own studies.steps cannot exceed its (shorter) training
        studies = dataclasses.replace(config.studies, steps=min(config.studies.steps, train.steps))
        return dataclasses.replace(config, model=model, train=train, studies=studies)

    def fields(self, config: Config) -> dict[str, object]:
        """The study fields of its metrics, training report and MLflow tags: those of a main
        run of its own config (`config`), under its study."""
        return {**main_fields(self.config(config)), "study": self.study}


def scaled(value: int, fraction: float) -> int:
    """max(1, round(fraction x value)): a step count scaled to a shorter run."""
    return max(1, int(math.floor(fraction * value + 0.5)))


def annealed(train: TrainConfig, steps: int) -> TrainConfig:
    """The training settings of a `steps`-step run on the schedule of train.steps, scaled:
    the lr halved every lr_halve_every x steps / train.steps steps (as many halvings), the
    temperature's lr times train.steps / steps (sigma at its floor after the same share of
    the run), checkpoints at the same shares. At steps = train.steps: train itself."""
    if steps == train.steps:
        return train
    share = steps / train.steps
    return dataclasses.replace(
        train,
        steps=steps,
        lr_halve_every=scaled(train.lr_halve_every, share),
        t_lr=train.t_lr / share,
        checkpoint_every=scaled(train.checkpoint_every, share),
    )


def main_fields(config: Config) -> dict[str, object]:
    """The study fields of a main run."""
    l2g = config.model.l2g
    return {"study": "main", "variant": l2g.variant, "m": l2g.m, "nn": l2g.nn,
            "fraction": config.train.fraction, "steps": config.train.steps}  # fmt: skip


def parse_key(key: str) -> StudyRun:
    """The study run of a key (module docstring); a clear error for anything else."""
    match = _KEY.match(key)
    if not match or match["model"] not in MODELS:
        raise ConfigError(
            f"{key!r} is not a study run: expected <model>.<setting>, model one of "
            f"{sorted(MODELS)}, setting ref, no_sample, fps, no_proj, m<int>, nn<int> or "
            "f<fraction> (e.g. l2g.fps, l2g_deco.m50, gpnet.f0.25)"
        )
    model, setting = match["model"], match["setting"]
    is_l2g = MODELS[model][0] == "l2g"
    if setting == "ref":
        run = StudyRun(key, "reference", model)
    elif setting in ("no_sample", "fps", "no_proj"):
        run = StudyRun(key, "ablation", model, variant=setting)
    elif setting.startswith("nn"):
        run = StudyRun(key, "robustness", model, nn=int(setting[2:]))
    elif setting.startswith("m"):
        run = StudyRun(key, "robustness", model, m=int(setting[1:]))
    else:
        try:
            fraction = float(setting[1:])
        except ValueError:
            raise ConfigError(f"{key!r}: {setting[1:]!r} is not a fraction") from None
        run = StudyRun(key, "fractions", model, fraction=fraction)
    if run.study != "fractions" and not is_l2g:
        raise ConfigError(f"{key!r}: the {run.study} study runs L2G networks only")
    return run


def study_runs(config: Config) -> list[StudyRun]:
    """Every study run of a profile, in the order the DVC stages list them."""
    s = config.studies
    keys = [f"{model}.ref" for model in s.models]
    keys += [f"l2g.{variant}" for variant in s.ablation]
    keys += [f"{model}.m{m}" for model in s.models for m in s.m]
    keys += [f"{model}.nn{nn}" for model in s.models for nn in s.nn]
    keys += [f"{model}.f{f:g}" for model in s.fraction_models for f in s.fractions]
    return [parse_key(k) for k in keys]
