"""Typed config: merging, and one-paragraph errors that name the key, the value and the fix."""

import subprocess
import sys

import pytest

from marl_viv.config import Cfg, PlantCfg, field_docs, load_config
from marl_viv.errors import ConfigError


def test_defaults_and_overrides():
    cfg = load_config(overrides=["plant.u_reduced=8.5", "reward.w_u=0.2", "env.actuation=underactuated"])
    assert isinstance(cfg, Cfg)
    assert cfg.plant.u_reduced == 8.5 and cfg.reward.w_u == 0.2 and cfg.env.actuation == "underactuated"
    assert cfg.plant.fn_up_hz == 1.35 and cfg.obs.history == 15 and cfg.reward.window == 5


def test_every_field_of_every_config_class_has_a_docstring():
    import dataclasses

    from marl_viv.config import EnvCfg, ObsCfg, RewardCfg, TrainCfg

    missing = [f"{cls.__name__}.{f.name}" for cls in (Cfg, PlantCfg, EnvCfg, ObsCfg, RewardCfg, TrainCfg)
               for f in dataclasses.fields(cls) if f.name not in field_docs(cls)]
    assert not missing


def test_unknown_key_suggests_the_closest():
    with pytest.raises(ConfigError, match=r"Unknown config key 'plant.u_reducd'.*Did you mean 'plant.u_reduced'"):
        load_config(overrides=["plant.u_reducd=7"])


def test_wrong_type_names_key_and_value():
    with pytest.raises(ConfigError, match=r"plant.u_reduced.*'fast'"):
        load_config(overrides=["plant.u_reduced=fast"])


def test_out_of_range_and_bad_choice():
    with pytest.raises(ConfigError, match=r"'plant.zeta_up' has the value -0.1.*\[0.0, 0.5\]"):
        load_config(overrides=["plant.zeta_up=-0.1"])
    with pytest.raises(ConfigError, match=r"'env.arrangement' has the value 'diagonal'.*'inline', 'staggered'"):
        load_config(overrides=["env.arrangement=diagonal"])


def test_override_without_equals():
    with pytest.raises(ConfigError, match="not of the form key=value"):
        load_config(overrides=["plant.u_reduced"])


def test_cli_error_is_one_paragraph_without_traceback():
    res = subprocess.run([sys.executable, "-m", "marl_viv.calibrate", "plant.u_reducd=7"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2
    assert "Did you mean 'plant.u_reduced'" in res.stderr
    assert "Traceback" not in res.stderr


def test_malformed_yaml_value_and_file_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"The override 'train.hidden=\[16'.*not valid YAML.*\[64,64\]"):
        load_config(overrides=["train.hidden=[16"])
    bad = tmp_path / "broken.yaml"
    bad.write_text("plant:\n  u_reduced: [7\n")
    with pytest.raises(ConfigError, match=r"broken.yaml is not valid YAML") as err:
        load_config(files=[bad])
    assert "\n" not in str(err.value)
