"""Estimator registry: entry-point discovery, unknown and broken plugins, config overrides."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

from slacbench.estimators import registry
from slacbench.estimators.base import ConfigError, apply_overrides
from slacbench.estimators.dead_reckoning import DeadReckoningEstimator


def test_builtin_is_registered_like_a_plugin():
    assert registry.load("dead-reckoning") is DeadReckoningEstimator


def test_unknown_name_lists_registered():
    with pytest.raises(registry.RegistryError, match="unknown estimator 'nope'.*dead-reckoning"):
        registry.load("nope")


def test_broken_plugin_is_an_error_naming_it(monkeypatch):
    fake = [EntryPoint(name="broken", value="no_such_module_xyz:Thing", group=registry.GROUP)]
    monkeypatch.setattr(registry, "entry_points", lambda group: fake)
    with pytest.raises(registry.RegistryError, match="'broken'.*no_such_module_xyz"):
        registry.load("broken")


def test_plugin_that_is_not_an_estimator(monkeypatch):
    fake = [EntryPoint(name="notone", value="json:dumps", group=registry.GROUP)]
    monkeypatch.setattr(registry, "entry_points", lambda group: fake)
    with pytest.raises(registry.RegistryError, match="not an Estimator"):
        registry.load("notone")


def test_overrides_convert_types_and_reject_unknown_keys():
    from slacbench_example_plugin import ConstantVelocityConfig

    cfg = apply_overrides(ConstantVelocityConfig(), {"blend": "0.5"})
    assert cfg.blend == 0.5
    with pytest.raises(ConfigError, match="unknown setting 'blnd'"):
        apply_overrides(cfg, {"blnd": "1"})
    with pytest.raises(ConfigError, match="cannot read"):
        apply_overrides(cfg, {"blend": "abc"})
    with pytest.raises(ConfigError, match="blend must be"):
        apply_overrides(cfg, {"blend": "2.0"})
    est = registry.create("dead-reckoning", {"propagate_covariance": "false"})
    assert est.config.propagate_covariance is False


def test_python_values_override_as_their_text_would():
    from slacbench.estimators.ekf import EKFConfig

    config = apply_overrides(EKFConfig(), {"change_detection": True, "iterations": 3,
                                           "gate_chi2": 13.8})
    assert config.change_detection is True and config.iterations == 3
    assert config == apply_overrides(EKFConfig(), {"change_detection": "true",
                                                   "iterations": "3", "gate_chi2": "13.8"})
    with pytest.raises(ConfigError, match="iterations"):
        apply_overrides(EKFConfig(), {"iterations": 1.5})
