from pathlib import Path

import pytest
import yaml

from l2g.config import CATEGORIES, ConfigError
from l2g.params import config_from_dict, default_params, load_config

ROOT = Path(__file__).resolve().parents[1]


def test_params_yaml_mirrors_the_dataclass_defaults():
    assert yaml.safe_load((ROOT / "params.yaml").read_text()) == default_params()


@pytest.mark.parametrize("profile", ["smoke", "cpu-full", "paper"])
def test_every_profile_loads(profile):
    cfg = load_config(ROOT / "params.yaml", profile)
    assert set(cfg.objects.synthetic.categories) <= set(CATEGORIES)


def test_unknown_key_is_named(tmp_path):
    data = default_params()
    data["render"]["view"] = 3
    with pytest.raises(ConfigError, match=r"render\.view"):
        config_from_dict(data, "p.yaml")


def test_mistyped_value_is_named():
    data = default_params()
    data["annotate"]["candidates"] = "many"
    with pytest.raises(ConfigError, match=r"annotate\.candidates"):
        config_from_dict(data)
    data = default_params()
    data["render"]["elevation_deg"] = [20.0]
    with pytest.raises(ConfigError, match=r"render\.elevation_deg"):
        config_from_dict(data)


def test_missing_key_is_named():
    data = default_params()
    del data["render"]["views"]
    with pytest.raises(ConfigError, match=r"render\.views"):
        config_from_dict(data)


def test_profile_with_unknown_key_is_refused(tmp_path):
    (tmp_path / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    (tmp_path / "bad.yaml").write_text("annotate:\n  candidate: 5\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*annotate\.candidate"):
        load_config(tmp_path / "params.yaml", tmp_path / "bad.yaml")


def test_invalid_values_are_refused():
    data = default_params()
    data["objects"]["synthetic"]["categories"] = ["teapot"]
    with pytest.raises(ConfigError, match="teapot"):
        config_from_dict(data)
    data = default_params()
    data["annotate"]["sim_mode"] = "slow"
    with pytest.raises(ConfigError, match="sim_mode"):
        config_from_dict(data)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("render.width", 0, r"render\.width must be > 0"),
        ("render.height", 8, r"render: width and height must be >= 16 pixels"),
        ("render.width", -640, r"render\.width must be > 0"),
        ("render.noise_std", float("inf"), r"'render\.noise_std' must be a finite number"),
        ("render.fov_y_deg", 180.0, r"render\.fov_y_deg must be in \(0, 180\)"),
        ("render.distance", [0.6, 0.45], r"render\.distance must satisfy lo <= hi"),
        ("train.lr", -1.0, r"train\.lr must be > 0"),
        ("train.lr", float("nan"), r"'train\.lr' must be a finite number"),
        ("train.weight_decay", -1e-4, r"train\.weight_decay must be >= 0"),
        ("train.seeds", [], r"train\.seeds must list each seed once"),
        ("train.seeds", [0, 0], r"train\.seeds must list each seed once"),
        ("train.seeds", [-1], r"train\.seeds must be >= 0"),
        ("train.device", "tpu", r"train\.device must be auto, cpu, cuda or cuda:N"),
        ("pretrain.device", "cuda:x", r"pretrain\.device must be"),
        ("objects.synthetic.categories", [], r"objects\.synthetic\.categories must name"),
        ("objects.synthetic.train", 0, r"objects\.synthetic\.train must be > 0"),
        ("objects.synthetic.density", 0.0, r"objects\.synthetic\.density must be > 0"),
        ("objects.external.count", 0, r"objects\.external\.count must be > 0"),
        ("annotate.mu", 0.0, r"annotate\.mu must be > 0"),
        ("model.l2g.m", 0, r"model\.l2g\.m must be > 0"),
        ("model.l2g.m", 5000, r"model\.l2g\.m \(5000\) must be <= model\.points \(1024\)"),
        ("evaluate.max_angle_deg", 0.0, r"evaluate\.max_angle_deg must be in \(0, 180\]"),
        ("evaluate.max_distance", -0.01, r"evaluate\.max_distance must be > 0"),
        ("evaluate.score_min", float("nan"), r"'evaluate\.score_min' must be a finite number"),
    ],
)
def test_values_out_of_range_are_refused_with_their_key(key, value, message):
    data = default_params()
    *path, last = key.split(".")
    node = data
    for part in path:
        node = node[part]
    node[last] = value
    with pytest.raises(ConfigError, match=message):
        config_from_dict(data, "p.yaml")


def test_a_key_given_twice_is_refused(tmp_path):
    text = (ROOT / "params.yaml").read_text().replace("  views: 5\n", "  views: 5\n  views: 7\n", 1)
    (tmp_path / "params.yaml").write_text(text)
    with pytest.raises(
        ConfigError, match=r"params\.yaml: not valid YAML at line \d+.*duplicate key 'views'"
    ):
        load_config(tmp_path / "params.yaml")
    (tmp_path / "p.yaml").write_text("train:\n  steps: 10\ntrain:\n  steps: 20\n")
    with pytest.raises(ConfigError, match="duplicate key 'train'"):
        load_config(ROOT / "params.yaml", tmp_path / "p.yaml")
    (tmp_path / "folder.yaml").mkdir()
    with pytest.raises(ConfigError, match="a directory, not a params file"):
        load_config(tmp_path / "folder.yaml")


def test_repro_refuses_a_params_file_dvc_would_not_read(tmp_path):
    from l2g.repro import repro_command

    assert repro_command(ROOT / "params.yaml", "default") == ["dvc", "repro"]
    other = tmp_path / "mine.yaml"
    other.write_text((ROOT / "params.yaml").read_text())
    with pytest.raises(ConfigError, match=r"mine\.yaml: `dvc repro` reads the params\.yaml"):
        repro_command(other, "default")
    with pytest.raises(ConfigError, match="file not found"):
        repro_command(tmp_path / "missing" / "params.yaml", "default")


MINE = "profile: mine\npaths: {{data: {data}, reports: {reports}}}\n"


@pytest.mark.parametrize(
    ("data", "reports", "message"),
    [
        ("data/profiles/mine", "reports/", r"writes into the default profile's reports/"),
        ("./data", "reports/profiles/mine", r"writes into the default profile's data/"),
        ("data/synthetic", "reports/profiles/mine", r"default profile's data/ \(paths.data"),
        ("data/profiles", "reports/profiles/mine", r"a folder of its own under data/profiles/"),
        ("data/profiles/smoke", "reports/profiles/mine", r"overlaps the folder .* profile smoke"),
        ("data/profiles/smoke/x", "reports/profiles/mine", r"overlaps .*data/profiles/smoke "),
        ("data/profiles/mine", "reports/profiles/./paper/", r"overlaps .* profile paper"),
        ("scratch/mine", "reports/profiles/mine", r"writes outside the data/"),
    ],
)
def test_a_profile_may_not_write_the_defaults_or_another_profiles_folders(
    tmp_path, data, reports, message
):
    """Each folder resolved (trailing slashes, ./, links) before it is compared: never the
    default's, inside the default's outputs, nor equal to, inside or around another's."""
    (tmp_path / "mine.yaml").write_text(MINE.format(data=data, reports=reports))
    with pytest.raises(ConfigError, match=message):
        load_config(ROOT / "params.yaml", tmp_path / "mine.yaml")


def test_a_profile_folder_that_is_a_link_elsewhere_is_refused(tmp_path):
    import shutil

    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "profiles", tmp_path / "profiles")
    (tmp_path / "mine.yaml").write_text(
        MINE.format(data="data/profiles/mine/", reports="./reports/profiles/mine")
    )
    config = load_config(tmp_path / "params.yaml", tmp_path / "mine.yaml")  # normalised: fine
    assert config.paths.data_root == Path("data/profiles/mine")
    (tmp_path / "data" / "profiles").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "data" / "profiles" / "mine").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ConfigError, match=r"resolves to .*elsewhere, outside .*a link below data/"):
        load_config(tmp_path / "params.yaml", tmp_path / "mine.yaml")


@pytest.mark.parametrize("name", ["profile: default\n", ""])
def test_the_name_default_is_params_yamls_alone(tmp_path, name):
    (tmp_path / "mine.yaml").write_text(f"{name}train: {{steps: 400}}\n")
    with pytest.raises(ConfigError, match="the profile name 'default' is params.yaml's"):
        load_config(ROOT / "params.yaml", tmp_path / "mine.yaml")
    text = (ROOT / "params.yaml").read_text().replace("  data: data ", "  data: data/x ", 1)
    (tmp_path / "params.yaml").write_text(text)
    with pytest.raises(ConfigError, match="paths.data of the default profile must be data/"):
        load_config(tmp_path / "params.yaml")


def test_a_dvc_experiment_of_a_profile_is_its_own_folders(tmp_path):
    """`dvc exp run -S` writes the smoke profile's keys into params.yaml: loaded without an
    overlay, it is the smoke profile, not one overlapping smoke.yaml's folders."""
    import shutil

    from dvc.utils.hydra import apply_overrides

    from l2g.repro import profile_overrides

    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "profiles", tmp_path / "profiles")
    apply_overrides(tmp_path / "params.yaml", profile_overrides(ROOT / "params.yaml", "smoke"))
    assert load_config(tmp_path / "params.yaml").paths.data == "data/profiles/smoke"


def _mine(tmp_path, **sections) -> Path:
    path = tmp_path / "mine.yaml"
    paths = {"data": "data/profiles/mine", "reports": "reports/profiles/mine"}
    path.write_text(yaml.safe_dump({"profile": "mine", "paths": paths, **sections}))
    return path


@pytest.mark.parametrize(
    ("sections", "message"),
    [
        (
            {"render": {"width": 100000, "height": 100000}},
            r"render.width x render.height "
            r"\(100,000 x 100,000\) needs at least 298.0 GiB",
        ),
        ({"model": {"points": 10**8}}, r"model.points \(100,000,000\) needs at least 25.0 GiB"),
        ({"train": {"batch_size": 10**6}}, r"model.points x train.batch_size \(1,024 x 1,000,000"),
        ({"annotate": {"candidates": 10**12}}, r"annotate.candidates \(1,000,000,000,000\)"),
        ({"budget": {"settings": {"batch12": {"batch_size": 10**6}}}}, r"settings.batch12"),
    ],  # fmt: skip
)
def test_a_size_that_cannot_fit_is_refused_before_anything_runs(
    tmp_path, monkeypatch, sections, message
):
    import l2g.params as P

    monkeypatch.setattr(P, "machine_memory", lambda: 16 * 2**30)
    with pytest.raises(ConfigError, match=message + r".* more than this machine's 16.0 GiB"):
        load_config(ROOT / "params.yaml", _mine(tmp_path, **sections))


def test_the_size_check_is_the_configs_own_arithmetic(tmp_path, monkeypatch):
    """4000 points x batch 6 x 4 bytes x (3 + 64 point features) fit exactly; one more point
    does not (the budget's batch12 setting here at batch 6 too)."""
    import l2g.params as P

    monkeypatch.setattr(P, "machine_memory", lambda: 4000 * 6 * 4 * (3 + 64))
    fits = {"model": {"points": 4000}, "train": {"batch_size": 6}, "render": {"width": 16,
            "height": 16}, "budget": {"settings": {"batch12": {"batch_size": 6}}}}  # fmt: skip
    assert load_config(ROOT / "params.yaml", _mine(tmp_path, **fits)).model.points == 4000
    fits["model"]["points"] = 4001
    with pytest.raises(ConfigError, match=r"model.points x train.batch_size \(4,001 x 6\)"):
        load_config(ROOT / "params.yaml", _mine(tmp_path, **fits))


@pytest.mark.parametrize(
    ("sections", "message"),
    [
        ({"evaluate": {"ks": [10, 30, 10]}}, r"evaluate.ks must be distinct"),
        ({"studies": {"m": [25, 2000]}}, r"studies.m \[25, 2000\] .* <= model.points \(1024\)"),
        ({"studies": {"nn": [5, 5]}}, r"studies.nn \[5, 5\] must list each value once"),
    ],
)
def test_duplicate_ks_and_sweeps_past_the_cloud_are_refused(tmp_path, sections, message):
    with pytest.raises(ConfigError, match=message):
        load_config(ROOT / "params.yaml", _mine(tmp_path, **sections))
