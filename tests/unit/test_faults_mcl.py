"""Kidnapping: AMCL's recovery (the ``recovery`` preset) re-localizes laser MCL after the robot
is carried away; dead reckoning cannot."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from slacbench.core.occupancy import rasterize_room
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators import registry
from slacbench.estimators.base import apply_overrides
from slacbench.estimators.mcl import FreeSpaceSampler, MCLConfig, kld_resample
from slacbench.eval.pipeline import estimator_rng

#: Frame of the kidnap: tiny-2cam at 5 Hz, carried away at 8 s.
KIDNAP_FRAME = 40
#: Seed 5 puts the robot down 2.0 m away; of seeds 0-9, the one where the recovery decides
#: whether MCL finds the robot again within the drive (measured: back under 0.5 m from frame
#: 81 with the recovery, lost to the end without it).
SEED = 5


@cache
def _kidnapped(seed: int) -> Recording:
    return SourceSpec("tiny-2cam", scenario_set=(("kidnap.time_s", 8.0),
                                                 ("robot.duration", 40.0))).load(seed)


def _errors(rec: Recording, overrides: dict[str, str], name: str = "mcl"
            ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    est = registry.create(name, overrides).run(rec, estimator_rng(SEED))
    assert rec.ground_truth is not None and rec.ground_truth.robot is not None
    truth = rec.ground_truth.robot
    return np.hypot(*(est.robot[:, :2] - truth[:, :2]).T), est.diagnostics


def test_recovery_preset_is_ros_amcl_values_and_default_is_off() -> None:
    cfg = apply_overrides(MCLConfig(), {"preset": "recovery"})
    assert (cfg.recovery_alpha_slow, cfg.recovery_alpha_fast) == (0.001, 0.1)
    assert MCLConfig.from_preset("default") == MCLConfig()
    assert MCLConfig().recovery_alpha_slow == MCLConfig().recovery_alpha_fast == 0.0


def test_kidnap_is_recovered_with_recovery_and_not_without() -> None:
    rec = _kidnapped(SEED)
    truth = rec.ground_truth.robot  # type: ignore[union-attr]
    jump = np.hypot(*(truth[KIDNAP_FRAME, :2] - truth[KIDNAP_FRAME - 1, :2]))
    assert jump > 1.5  # really carried away

    err, diag = _errors(rec, {"preset": "recovery"})
    assert err[:KIDNAP_FRAME].max() < 0.3
    assert err[KIDNAP_FRAME] > 1.0
    injection = diag["injection"]
    assert np.all(injection[:KIDNAP_FRAME] == 0.0)  # localized: w_fast never fell below w_slow
    assert injection[KIDNAP_FRAME:].max() > 0.0  # the kidnap made it inject free-space poses
    # Back under 0.5 m within 50 frames (10 s) and stays there to the end.
    assert err[KIDNAP_FRAME + 50:].max() < 0.5

    off, off_diag = _errors(rec, {})
    assert np.all(off_diag["injection"] == 0.0)
    assert off[-20:].min() > 1.0  # without recovery it is still lost at the end

    dead, _ = _errors(rec, {}, "dead-reckoning")
    # The odometry never learns of the kidnap: never back under 0.5 m.
    assert dead[KIDNAP_FRAME:].min() > 0.5 and np.median(dead[KIDNAP_FRAME:]) > 1.0


def test_recovery_run_is_reproducible_from_the_seed() -> None:
    rec = _kidnapped(SEED).window(0, 90)
    a = registry.create("mcl", {"preset": "recovery"}).run(rec, estimator_rng(3))
    b = registry.create("mcl", {"preset": "recovery"}).run(rec, estimator_rng(3))
    np.testing.assert_array_equal(a.robot, b.robot)
    np.testing.assert_array_equal(a.diagnostics["injection"], b.diagnostics["injection"])


@pytest.mark.parametrize("seed", [0, 1])
def test_injected_poses_are_free_cells_drawn_from_the_generator(seed: int) -> None:
    # paper-3cam's room: a table in one corner is occupied space inside the walls.
    grid = rasterize_room(8.0, 6.0, load_scenario("paper-3cam").room.furniture)
    free = FreeSpaceSampler.of(grid)
    cfg = MCLConfig(min_particles=2000, max_particles=2000)
    stuck = np.tile([2.0, 2.0, 0.0], (2000, 1))
    out = kld_resample(stuck, np.ones(2000), 1.0, cfg, free, np.random.default_rng(seed))
    rows, cols = grid.world_to_cell(out[:, :2])
    assert np.all(grid.free[rows, cols])
    table = ((out[:, 0] > 6.93) & (out[:, 0] < 7.87) & (out[:, 1] > 4.93)
             & (out[:, 1] < 5.87))
    assert not table.any()  # never on the table
    assert out[:, 0].min() < 1.0 and out[:, 0].max() > 7.0  # spread over the room
    again = kld_resample(stuck, np.ones(2000), 1.0, cfg, free, np.random.default_rng(seed))
    np.testing.assert_array_equal(out, again)
    other = kld_resample(stuck, np.ones(2000), 1.0, cfg, free, np.random.default_rng(seed + 7))
    assert not np.array_equal(out, other)
