from pathlib import Path

import pytest
import yaml

from l2g.config import CATEGORIES, ConfigError, config_from_dict, default_params, load_config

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
