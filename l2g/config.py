"""Typed configuration: one dataclass per section of params.yaml, each checking its own
ranges (l2g.params reads params.yaml and a profile overlay into them).

params.yaml is the default profile, grouped by stage; a profile (profiles/<name>.yaml)
overrides some of its keys. Both are checked against the dataclasses below: an unknown
key, a missing key or a value of the wrong type is an error that names the key and the
file, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from l2g.errors import ConfigError
from l2g.sets import DataConfig
from l2g.workers.pool import WorkersConfig

CATEGORIES = ("bowl", "bottle", "mug", "cylinder", "cuboid", "tissue_box", "soda_can", "toy_car")
# the ShapeNetSem-8 categories; l2g.data.objects.procedural generates each


POSITIVE, NON_NEGATIVE = "> 0", ">= 0"


DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")


def _device(value: str, key: str) -> None:
    if not DEVICE.fullmatch(value):
        raise ConfigError(f"{key} must be auto, cpu, cuda or cuda:N, got {value!r}")


def _ranges(obj: Any, section: str, **rules: str) -> None:
    """Each named field of `obj` (a number, or a tuple of numbers) is POSITIVE or
    NON_NEGATIVE; the error names the key as params.yaml spells it. Floats are finite
    already (`_coerce`)."""
    for name, rule in rules.items():
        value = getattr(obj, name)
        for v in value if isinstance(value, tuple) else (value,):
            if not (v > 0 if rule == POSITIVE else v >= 0):
                raise ConfigError(f"{section}.{name} must be {rule}, got {value!r}")


@dataclass(frozen=True)
class SyntheticObjectsConfig:
    """The procedural ShapeNetSem-8-like set: objects per category and split."""

    categories: tuple[str, ...] = CATEGORIES
    train: int = 8
    val: int = 2
    test: int = 4
    seed: int = 0
    density: float = 2.0  # kg/m^3, the GPNet simulator's volume * 2000 * 0.001

    def __post_init__(self) -> None:
        unknown = sorted(set(self.categories) - set(CATEGORIES))
        if unknown:
            raise ConfigError(
                f"objects.synthetic.categories: unknown {unknown}; known {CATEGORIES}"
            )
        if not self.categories or len(set(self.categories)) != len(self.categories):
            raise ConfigError(
                "objects.synthetic.categories must name each category once, at least one"
            )
        _ranges(self, "objects.synthetic", train=POSITIVE, val=NON_NEGATIVE, test=NON_NEGATIVE,
                seed=NON_NEGATIVE, density=POSITIVE)  # fmt: skip


@dataclass(frozen=True)
class ExternalObjectsConfig:
    """Meshes nobody here wrote (pybullet_data), dropped into stable resting poses."""

    count: int = 40  # source meshes; each gives up to max_poses objects
    max_poses: int = 2
    drops: int = 12  # random drops per mesh to find its resting poses
    drop_density: float = 500.0  # kg/m^3, realistic, for finding resting poses only
    density: float = 2.0  # kg/m^3, the simulator's labelling density (as the synthetic set)
    seed: int = 0

    def __post_init__(self) -> None:
        _ranges(self, "objects.external", count=POSITIVE, max_poses=POSITIVE, drops=POSITIVE,
                drop_density=POSITIVE, density=POSITIVE, seed=NON_NEGATIVE)  # fmt: skip


@dataclass(frozen=True)
class ObjectsConfig:
    synthetic: SyntheticObjectsConfig = field(default_factory=SyntheticObjectsConfig)
    external: ExternalObjectsConfig = field(default_factory=ExternalObjectsConfig)


@dataclass(frozen=True)
class RenderConfig:
    """Virtual depth cameras on the upper hemisphere looking at the object."""

    views: int = 5
    width: int = 640
    height: int = 480
    fov_y_deg: float = 45.0
    elevation_deg: tuple[float, float] = (20.0, 70.0)
    distance: tuple[float, float] = (0.45, 0.6)  # m, camera to the object's centre
    noise_std: float = 0.0  # m, Gaussian depth noise along each ray
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.elevation_deg
        if not 0.0 < lo <= hi <= 90.0:
            raise ConfigError(f"render.elevation_deg must satisfy 0 < lo <= hi <= 90, got {lo, hi}")
        if self.views < 1:
            raise ConfigError("render.views must be >= 1")
        _ranges(self, "render", width=POSITIVE, height=POSITIVE, distance=POSITIVE,
                noise_std=NON_NEGATIVE, seed=NON_NEGATIVE)  # fmt: skip
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"render: width and height must be >= 16 pixels, got "
                              f"{self.width} x {self.height}")  # fmt: skip
        if not 0.0 < self.fov_y_deg < 180.0:
            raise ConfigError(f"render.fov_y_deg must be in (0, 180), got {self.fov_y_deg}")
        if self.distance[0] > self.distance[1]:
            raise ConfigError(f"render.distance must satisfy lo <= hi, got {self.distance}")


@dataclass(frozen=True)
class AnnotateConfig:
    """Antipodal candidates on the mesh, each labelled by the simulator."""

    candidates: int = 3000  # per object: contact pairs x pitch angles
    angles: int = 9  # pitch angles per pair, evenly spaced over [0, pi]
    mu: float = 0.5  # friction coefficient of the antipodal test
    max_width: float = 0.085  # m
    enclosing_share: float = 0.5  # pairs across the whole object (vs first opposite wall)
    sim_mode: Literal["fast", "faithful"] = "fast"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.candidates < self.angles or self.angles < 1:
            raise ConfigError("annotate.candidates must be >= annotate.angles >= 1")
        if not 0.0 <= self.enclosing_share <= 1.0:
            raise ConfigError("annotate.enclosing_share must be in [0, 1]")
        _ranges(self, "annotate", mu=POSITIVE, max_width=POSITIVE, seed=NON_NEGATIVE)


@dataclass(frozen=True)
class EncoderConfig:
    """The PointNet++ MSG encoder's size against the paper's (REFERENCE.md): every SA layer's
    npoint (1024, 256, 64, 16) times npoint_factor, every MLP width times width_factor. The
    default profile halves the widths (64-d point and 576-d global features instead of 128 and
    1152) and takes 1/8 of the npoints (128 centres of its 1024 points, 1/8 of the cloud, the
    authors' 1024 of ~10^4 being 1/10) to train inside a CPU session; profiles/paper.yaml uses
    1.0 and 1.0."""

    npoint_factor: float = 0.125
    width_factor: float = 0.5

    def __post_init__(self) -> None:
        if not (0 < self.npoint_factor <= 1 and 0 < self.width_factor <= 1):
            raise ConfigError("model.encoder.npoint_factor and width_factor must be in (0, 1]")


@dataclass(frozen=True)
class L2GModelConfig:
    """L2G's sampler and heads (REFERENCE.md, "L2G details (code)").

    The authors feed the whole back-projected view (~10^4 points; our 640 x 480 views have a
    median of 10^4 object points too) with m = 500 contacts and nn = 100 neighbours. Profiles
    that feed fewer points keep m / N and nn / N (0.05 and 0.01): 50 and 10 at N = 1024.
    """

    m: int = 50
    nn: int = 10
    k: int = 10  # cloud points each sampled point is softly projected onto (SampleNet)
    t_init: float = 1.0
    sigma_floor: float = 0.01  # squared normalised units
    neighbour_xyz: bool = True  # coordinates beside the features the heads gather (deviation)
    # the sampling ablation (l2g.models.l2g_net.VARIANTS); "full" is L2G, set by the ablation study
    variant: Literal["full", "no_sample", "fps", "no_proj"] = "full"

    def __post_init__(self) -> None:
        _ranges(self, "model.l2g", m=POSITIVE, nn=POSITIVE, k=POSITIVE, t_init=POSITIVE,
                sigma_floor=POSITIVE)  # fmt: skip


@dataclass(frozen=True)
class DeCoModelConfig:
    """The DeCo encoder of the +DeCo models (l2g/models/deco.py; REFERENCE.md, "DeCo encoder").

    width_factor scales every width as model.encoder.width_factor does PointNet++'s (0.5: the
    same 64-d point and 576-d global features). finetune: train the pretrained encoder with the
    heads (the paper) or keep it frozen and compute each training view's features once. DeCo's
    per-edge filters make a training step ~40x PointNet++'s on a CPU (README, "Model
    deviations"), so the CPU profiles freeze it; profiles/paper.yaml fine-tunes."""

    width_factor: float = 0.5
    k_local: int = 8
    k_global: int = 24
    rank: int = 11
    finetune: bool = False

    def __post_init__(self) -> None:
        if not 0 < self.width_factor <= 1 or min(self.k_local, self.k_global, self.rank) < 1:
            raise ConfigError("model.deco: width_factor in (0, 1], k_local, k_global, rank >= 1")


@dataclass(frozen=True)
class GPNetModelConfig:
    """GPNet's heads and sampling (l2g/models/gpnet.py; REFERENCE.md, "GPNet details").

    region_width: the region networks' and heads' width (128 at the paper's scale). train_proposals:
    proposals per training view, positive_share of them antipodal-positive and success_share of
    those at a successful pair (the authors' 4000, 0.5, 0.5: 1000 / 1000 / 2000); grasp_samples:
    annotated grasps per view for the grasp classifier, grasp_positive_share of them successful (the
    authors' 1000 and 0.3). How many proposals are scored at test is evaluate.proposal_cap
    (evaluation) and every one in the timing stage."""

    region_width: int = 64
    train_proposals: int = 1000
    grasp_samples: int = 500
    positive_share: float = 0.5
    success_share: float = 0.5
    grasp_positive_share: float = 0.5
    angle_weight: float = 0.01

    def __post_init__(self) -> None:
        if min(self.region_width, self.train_proposals, self.grasp_samples) < 1:
            raise ConfigError("model.gpnet: region_width, train_proposals, grasp_samples >= 1")
        shares = (self.positive_share, self.success_share, self.grasp_positive_share)
        if not all(0 <= s <= 1 for s in shares):
            raise ConfigError(f"model.gpnet: each share must be in [0, 1], got {shares}")
        if self.angle_weight < 0:
            raise ConfigError("model.gpnet: angle_weight >= 0")


@dataclass(frozen=True)
class ModelConfig:
    """What the networks see and how big they are."""

    points: int = 1024  # fixed cloud size: each view is resampled to this many points
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    deco: DeCoModelConfig = field(default_factory=DeCoModelConfig)
    l2g: L2GModelConfig = field(default_factory=L2GModelConfig)
    gpnet: GPNetModelConfig = field(default_factory=GPNetModelConfig)

    def __post_init__(self) -> None:
        if self.points < 16:
            raise ConfigError("model.points must be >= 16")
        for key in ("m", "nn", "k"):
            if getattr(self.l2g, key) > self.points:
                raise ConfigError(f"model.l2g.{key} ({getattr(self.l2g, key)}) must be <= "
                                  f"model.points ({self.points})")  # fmt: skip


# The trained models: name -> (network, encoder, encoder initialisation). "pretrained" starts
# from the pretrain_deco stage's weights; l2g_deco_scratch is the control (an untrained DeCo).
MODELS: dict[str, tuple[str, str, str]] = {
    "l2g": ("l2g", "pointnet2", "scratch"),
    "l2g_deco": ("l2g", "deco", "pretrained"),
    "l2g_deco_scratch": ("l2g", "deco", "scratch"),
    "gpnet": ("gpnet", "pointnet2", "scratch"),
    "gpnet_deco": ("gpnet", "deco", "pretrained"),
}


@dataclass(frozen=True)
class PretrainConfig:
    """DeCo's self-supervised pretraining (l2g/training/pretrain.py): denoising and contrast on
    full-object clouds of a procedural corpus (never a test object), in the frame the downstream
    models see (the table frame scaled by NORMALISE; the paper: ShapeNetPart in the unit sphere).
    noise: the denoising task's Gaussian std in those units. val_shapes: held-out corpus shapes
    the pretext metrics are measured on (S = batch_size shapes per contrastive batch)."""

    shapes: int = 1000
    val_shapes: int = 64
    points: int = 1024
    steps: int = 150
    batch_size: int = 4
    lr: float = 1.0e-3
    noise: float = 0.02
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        if min(self.shapes, self.val_shapes, self.steps) < 1 or self.batch_size < 2:
            raise ConfigError("pretrain: shapes, val_shapes, steps >= 1 and batch_size >= 2")
        if self.points < 32 or self.noise <= 0 or self.lr <= 0:
            raise ConfigError("pretrain: points >= 32, noise > 0, lr > 0")
        _ranges(self, "pretrain", seed=NON_NEGATIVE)
        _device(self.device, "pretrain.device")


@dataclass(frozen=True)
class TrainConfig:
    """One training loop for every model (l2g/training/train.py).

    The paper trains 500 epochs of one random view per shape at batch 1 (~98k steps), lr 1e-4
    halved every 100 epochs. Here the length is in optimiser steps (the CPU profiles use lr
    1e-3 for their ~120x fewer steps: README, "Model deviations"), the lr is halved every
    lr_halve_every steps (a fifth of the run, as 100 of 500 epochs), and the temperature t
    has its own learning rate t_lr so that sigma reaches its floor inside the run as it does
    by epoch 100 in the paper (REFERENCE.md).
    """

    models: tuple[str, ...] = ("l2g", "gpnet")  # on PointNet++ (DVC stages train, evaluate)
    # on DeCo (train_deco, evaluate_deco: they also depend on DeCo's code and pretrained weights)
    deco_models: tuple[str, ...] = ("l2g_deco", "gpnet_deco")
    seeds: tuple[int, ...] = (0,)
    steps: int = 800
    batch_size: int = 6  # (paper: 1; cpu-full: 8)
    lr: float = 1.0e-3
    weight_decay: float = 1.0e-4
    lr_halve_every: int = 160
    t_lr: float = 0.01
    checkpoint_every: int = 200
    log_every: int = 10
    classifier_grasps: int = 1000  # annotated grasps per cloud for the classifier
    classifier_positive: float = 0.3  # their positive share
    visible_radius: float = 0.0035  # m: a contact is visible within this of a cloud point
    # The classifier also scores the predicted grasps (the paper's L_class), labelled positive
    # within these of a positive annotation; weight 0: the authors' code (annotations only).
    predicted_weight: float = 1.0
    predicted_distance: float = 0.01  # m
    predicted_angle_deg: float = 15.0
    predicted_share: float = 0.0  # > 0: those labels reweighted to this positive share
    # the training objects: this share of each category (l2g.data.dataset.fraction_subset, nested,
    # drawn from data_seed, not the training seed); set by the sample-complexity study
    fraction: float = 1.0
    data_seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N

    def __post_init__(self) -> None:
        for key, kind in (("models", "pointnet2"), ("deco_models", "deco")):
            known = tuple(name for name, spec in MODELS.items() if spec[1] == kind)
            unknown = sorted(set(getattr(self, key)) - set(known))
            if unknown:
                raise ConfigError(f"train.{key}: unknown {unknown}; known {known}")
        if not self.models and not self.deco_models:
            raise ConfigError("train.models and train.deco_models: at least one model to train")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(
                f"train.seeds must list each seed once, at least one, got {self.seeds}"
            )
        if min(self.steps, self.batch_size, self.checkpoint_every, self.log_every) < 1:
            raise ConfigError("train.steps, batch_size, checkpoint_every, log_every must be >= 1")
        _ranges(self, "train", seeds=NON_NEGATIVE, lr=POSITIVE, weight_decay=NON_NEGATIVE,
                t_lr=NON_NEGATIVE, visible_radius=POSITIVE, data_seed=NON_NEGATIVE)  # fmt: skip
        _device(self.device, "train.device")
        if self.lr_halve_every < 1 or self.classifier_grasps < 1:
            raise ConfigError("train.lr_halve_every and classifier_grasps must be >= 1")
        if not 0.0 <= self.classifier_positive <= 1.0:
            raise ConfigError("train.classifier_positive must be in [0, 1]")
        if self.predicted_weight < 0 or self.predicted_distance <= 0:
            raise ConfigError("train.predicted_weight must be >= 0, predicted_distance > 0")
        if not 0.0 <= self.predicted_share < 1.0:
            raise ConfigError("train.predicted_share must be in [0, 1)")
        if not 0.0 < self.predicted_angle_deg <= 180.0:
            raise ConfigError("train.predicted_angle_deg must be in (0, 180]")
        if not 0.0 < self.fraction <= 1.0:
            raise ConfigError("train.fraction must be in (0, 1]")


AUTHORS_SCORE_MIN = 0.5  # the authors' score threshold (REFERENCE.md); figures at it beside


@dataclass(frozen=True)
class EvaluateConfig:
    """Predictions on the test sets and their metrics (l2g/evaluation/evaluate.py, REFERENCE.md).

    The test sets are the synthetic set's test split and the whole external set.
    views_per_object: the first this many views of each test object (0: every view).
    proposal_cap: GPNet scores at most this many of a cloud's proposals, drawn at random
    (0: every one, the authors'); how many were left out is in the metrics. The timing
    stage always scores every proposal.
    score_min: the authors' score threshold. With calibrate, an L2G model's threshold is
    instead the largest multiple of calibrate_step up to score_min that leaves at most
    calibrate_max_empty of the validation views without a grasp (l2g.evaluation.evaluate.calibrate);
    its metrics at AUTHORS_SCORE_MIN (0.5, whatever score_min is) are computed from the same
    predictions wherever they were cut lower, and reported beside.
    GPNet thresholds inside its inference, before its NMS: it keeps score_min."""

    score_min: float = 0.5
    calibrate: bool = True
    calibrate_max_empty: float = 0.1  # share of the validation views
    calibrate_step: float = 0.05
    max_width: float = 0.085  # m
    ks: tuple[int, ...] = (10, 30, 50, 100)  # top-k% levels
    max_distance: float = 0.025  # m, rule-based match: centre distance (strict <)
    max_angle_deg: float = 30.0  # rule-based match: rotation angle (strict <)
    sim_per_view: int = 0  # 0: simulate every prediction; else a rank-stratified subsample
    sim_mode: Literal["fast", "faithful"] = "fast"
    record_views_per_object: int = 1  # views of each object in the Rerun recording
    warmup: int = 3  # untimed predictions before the timed ones
    seed: int = 0
    views_per_object: int = 2
    proposal_cap: int = 4000

    def __post_init__(self) -> None:
        if self.views_per_object < 0 or self.proposal_cap < 0:
            raise ConfigError("evaluate.views_per_object, evaluate.proposal_cap must be >= 0")
        if not 0.0 <= self.score_min <= 1.0:
            raise ConfigError("evaluate.score_min must be in [0, 1]")
        _ranges(self, "evaluate", max_width=POSITIVE, max_distance=POSITIVE, warmup=NON_NEGATIVE,
                seed=NON_NEGATIVE)  # fmt: skip
        if not 0.0 < self.max_angle_deg <= 180.0:
            raise ConfigError(
                f"evaluate.max_angle_deg must be in (0, 180], got {self.max_angle_deg}"
            )
        if not 0.0 <= self.calibrate_max_empty < 1.0:
            raise ConfigError("evaluate.calibrate_max_empty must be in [0, 1)")
        if not 0.0 < self.calibrate_step <= 1.0:
            raise ConfigError("evaluate.calibrate_step must be in (0, 1]")
        ks = self.ks
        if not ks or min(ks) < 1 or max(ks) > 100 or len(set(ks)) < len(ks):
            raise ConfigError(f"evaluate.ks must be distinct percentages in [1, 100], got {ks}")
        if self.sim_per_view < 0 or self.record_views_per_object < 1:
            raise ConfigError(
                "evaluate.sim_per_view must be >= 0, evaluate.record_views_per_object >= 1"
            )


@dataclass(frozen=True)
class TimingConfig:
    """The time-complexity study (l2g.pipeline.timing_stage): every trained model of the
    profile (first seed) on the same clouds, in one process, after warm-up, raw cloud to
    grasps, GPNet scoring every proposal. clouds: the first views of the synthetic test
    split, at most this many (one per object, then the next view of each)."""

    clouds: int = 20
    warmup: int = 3

    def __post_init__(self) -> None:
        if self.clouds < 1 or self.warmup < 0:
            raise ConfigError("timing.clouds must be >= 1 and timing.warmup >= 0")


@dataclass(frozen=True)
class StudiesConfig:
    """The paper's studies (l2g/studies/runs.py; its Fig. 4), each run evaluated like the main runs
    on the synthetic test split.

    steps: the budget of the ablation and robustness runs; their reference (L2G, L2G+DeCo at
    the profile's m and nn) is the main run's own checkpoint at this step (the schedule is
    per step, so it is the run a `steps`-step training makes). ablation: L2G's sampler
    variants. models: the networks swept over m and nn. fractions (of the training objects,
    per category) for fraction_models, each trained for fraction x train.steps steps (equal
    epochs, as the authors' fixed 500); their subsets are drawn from data_seed."""

    steps: int = 300
    ablation: tuple[Literal["no_sample", "fps", "no_proj"], ...] = ("no_sample", "fps", "no_proj")
    models: tuple[str, ...] = ("l2g", "l2g_deco")
    m: tuple[int, ...] = (25, 100)
    nn: tuple[int, ...] = (5, 20)
    fraction_models: tuple[str, ...] = ("l2g", "gpnet", "l2g_deco", "gpnet_deco")
    fractions: tuple[float, ...] = (0.25, 0.5)
    data_seed: int = 0

    def __post_init__(self) -> None:
        if self.steps < 1 or min((*self.m, *self.nn), default=1) < 1:
            raise ConfigError("studies.steps, studies.m and studies.nn must be >= 1")
        _ranges(self, "studies", data_seed=NON_NEGATIVE)
        if any(not 0.0 < f < 1.0 for f in self.fractions):
            raise ConfigError("studies.fractions must lie in (0, 1) (1 is the main run)")
        l2g_nets = {name for name, spec in MODELS.items() if spec[0] == "l2g"}
        if not set(self.models) <= l2g_nets or not set(self.fraction_models) <= set(MODELS):
            raise ConfigError(
                f"studies.models must be L2G networks ({sorted(l2g_nets)}); "
                f"studies.fraction_models any of {sorted(MODELS)}"
            )


@dataclass(frozen=True)
class BudgetSetting:
    """One setting of the budget study: what it changes from the profile (None: the
    profile's value). points scales m and nn with it (m / N and nn / N kept, as the
    profiles do); lr_halvings: how many times the lr is halved over the run (the profile's
    train.steps / lr_halve_every otherwise). Keys left out of params.yaml are None."""

    SPARSE: ClassVar[bool] = True  # params.yaml lists only what a setting changes

    points: int | None = None
    npoint_factor: float | None = None
    width_factor: float | None = None
    batch_size: int | None = None
    lr: float | None = None
    lr_halvings: int | None = None
    t_lr: float | None = None
    sigma_floor: float | None = None

    def __post_init__(self) -> None:
        for key in ("points", "batch_size"):
            value = getattr(self, key)
            if value is not None and value < 1:
                raise ConfigError(f"budget setting {key} must be >= 1, got {value}")
        for key in ("npoint_factor", "width_factor"):
            value = getattr(self, key)
            if value is not None and not 0 < value <= 1:
                raise ConfigError(f"budget setting {key} must be in (0, 1], got {value}")
        for key in ("lr", "t_lr", "sigma_floor"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"budget setting {key} must be a finite number > 0, got {value}")
        if self.lr_halvings is not None and self.lr_halvings < 0:
            raise ConfigError(f"budget setting lr_halvings must be >= 0, got {self.lr_halvings}")


@dataclass(frozen=True)
class BudgetConfig:
    """The budget study (`l2g-exp budget`, l2g/studies/budget.py; not part of the default chain):
    each model of `models` trained under each setting for `seconds` of training time (the
    steps sized from a timed probe of `probe_steps` steps, the schedule annealed within them),
    evaluated on the synthetic set's validation objects (the first `views_per_object` views
    of each) at `evals` evenly spaced points of the run. Never on a test object."""

    seconds: float = 240.0
    evals: int = 4
    probe_steps: int = 8  # timed after as many warm-up steps (their median)
    views_per_object: int = 2
    models: tuple[str, ...] = ("l2g", "gpnet", "l2g_deco", "gpnet_deco")
    settings: dict[str, BudgetSetting] = field(
        default_factory=lambda: {
            "default": BudgetSetting(),
            # half the points (and m, nn), SA centres at the same 1/8 of the cloud
            "small": BudgetSetting(points=512, npoint_factor=0.0625),
            "large": BudgetSetting(points=2048, npoint_factor=0.25),  # twice, the former default
            "wide": BudgetSetting(width_factor=1.0),  # the paper's widths
            "batch12": BudgetSetting(batch_size=12),  # fewer, larger steps
        }
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"budget.seconds must be a finite number > 0, got {self.seconds}")
        if self.evals < 2 or self.probe_steps < 1 or self.views_per_object < 0:
            raise ConfigError("budget.evals must be >= 2, probe_steps >= 1, views_per_object >= 0")
        unknown = sorted(set(self.models) - set(MODELS))
        if unknown or not self.models:
            raise ConfigError(f"budget.models: unknown or none {unknown}; known {sorted(MODELS)}")
        if not self.settings:
            raise ConfigError("budget.settings must name at least one setting")
        for name in self.settings:
            if not re.fullmatch(r"[A-Za-z0-9_-]+", name):
                raise ConfigError(
                    f"budget.settings: {name!r} is not a plain name (letters, digits, - _)"
                )


@dataclass(frozen=True)
class PathsConfig:
    """Where a profile's outputs live, relative to the repository root. The default profile
    writes data/ and reports/ (its results are the committed ones); every other profile has
    folders of its own (data/profiles/<name>, reports/profiles/<name>), so that running it
    never touches the default's data or results and its report reads only its own runs."""

    data: str = "data"
    reports: str = "reports"

    def __post_init__(self) -> None:
        for key in ("data", "reports"):
            value = getattr(self, key)
            path = Path(value)
            if not value or path.is_absolute() or ".." in path.parts or path == Path("."):
                raise ConfigError(
                    f"paths.{key} must be a folder inside the repository, given relative "
                    f"to its root without '..', got {value!r}"
                )

    @property
    def data_root(self) -> Path:
        return Path(self.data)

    @property
    def reports_root(self) -> Path:
        return Path(self.reports)


@dataclass(frozen=True)
class Config:
    profile: str = "default"  # each profile sets its own name; reports say which made them
    paths: PathsConfig = field(default_factory=PathsConfig)
    data: DataConfig = field(default_factory=DataConfig)  # generated or imported (l2g/sets.py)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    annotate: AnnotateConfig = field(default_factory=AnnotateConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    studies: StudiesConfig = field(default_factory=StudiesConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    workers: WorkersConfig = field(default_factory=WorkersConfig)


def stage_hash(*sections: Any) -> str:
    """A short, stable hash of config sections (dataclasses), to tag outputs with."""
    blob = json.dumps([dataclasses.asdict(s) for s in sections], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
