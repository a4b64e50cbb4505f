"""The fault settings are declared once and shared by every camera estimator."""

from __future__ import annotations

import dataclasses

import pytest

from slacbench.estimators import registry
from slacbench.estimators.base import ConfigError
from slacbench.estimators.fault_settings import FaultSettings

CAMERA_ESTIMATORS = ("ekf", "gtsam-batch", "gtsam-isam2", "rbpf", "sir")
FAULT_FIELDS = tuple(f.name for f in dataclasses.fields(FaultSettings))


@pytest.mark.parametrize("name", CAMERA_ESTIMATORS)
def test_every_camera_estimator_takes_the_one_declaration(name: str) -> None:
    config_type = registry.load(name).config_type
    assert issubclass(config_type, FaultSettings)
    own = {f.name: f for f in dataclasses.fields(config_type)}
    base = {f.name: f for f in dataclasses.fields(FaultSettings)}
    for field in FAULT_FIELDS:  # not declared again with another default, bound or doc
        assert own[field].metadata == base[field].metadata, (name, field)
        assert own[field].default == base[field].default, (name, field)


@pytest.mark.parametrize("name", CAMERA_ESTIMATORS)
def test_one_validation_and_the_same_set_names(name: str) -> None:
    with pytest.raises(ConfigError, match=r"^change_count must be <= change_window \(4\), got 5$"):
        registry.create(name, {"change_window": "4", "change_count": "5"})
    with pytest.raises(ConfigError, match=r"change_window must be in \[1, 1000\], got 5000"):
        registry.create(name, {"change_window": "5000"})
    est = registry.create(name, {"change_detection": "true", "calibrate_odometry": "on"})
    assert est.config.change_detection and est.config.calibrate_odometry


def test_a_plugin_config_can_inherit_the_fault_settings() -> None:
    @dataclasses.dataclass(frozen=True)
    class MyConfig(FaultSettings):
        gain: float = 1.0

    assert MyConfig(change_window=20, change_count=12).change_count == 12
    with pytest.raises(ConfigError):
        MyConfig(change_window=3, change_count=4)
