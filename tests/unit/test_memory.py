"""Peak memory: every run reports the rise of resident memory during ``estimator.run`` as
``peak_memory_mb``, measured from outside the estimator (so plugins are measured too)."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import Estimate
from slacbench.estimators.dead_reckoning import DeadReckoningEstimator
from slacbench.eval import memory
from slacbench.eval.pipeline import run_estimator

#: What the test estimator holds on top of dead reckoning (bytes).
BLOCK = 96 * 2**20


class _HoldsABlock(DeadReckoningEstimator):
    """Dead reckoning that fills a 96 MB array during its run and frees it before returning."""

    def run(self, recording: Recording, rng: np.random.Generator) -> Estimate:
        block = np.ones(BLOCK // 8)  # written, so every page is resident
        time.sleep(0.05)  # held for ten sampling intervals
        estimate = super().run(recording, rng)
        del block
        return estimate


@pytest.fixture(scope="module")
def recording() -> Recording:
    sc = load_scenario("tiny-2cam")
    return simulate(replace(sc, robot=replace(sc.robot, duration=4.0)), seed=0)


@pytest.mark.parametrize("high_water", [True, False], ids=["kernel-peak", "sampled"])
def test_a_run_reports_the_array_its_estimator_allocated(recording: Recording,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        high_water: bool) -> None:
    if math.isnan(memory.resident_bytes()):
        pytest.skip("no /proc/self/statm on this system")
    if not high_water:  # the sampling thread alone must see it too
        monkeypatch.setattr(memory, "_reset_high_water", lambda: False)
    record = run_estimator(_HoldsABlock(), recording, 0, SourceSpec("tiny-2cam"),
                           with_bound=False)
    peak = record.metrics["peak_memory_mb"]
    assert BLOCK / memory.MB <= peak < BLOCK / memory.MB + 30, peak


def test_a_run_that_allocates_little_reports_little(recording: Recording) -> None:
    if math.isnan(memory.resident_bytes()):
        pytest.skip("no /proc/self/statm on this system")
    run_estimator(DeadReckoningEstimator(), recording, 0, SourceSpec("tiny-2cam"), with_bound=False)
    record = run_estimator(DeadReckoningEstimator(), recording, 0, SourceSpec("tiny-2cam"),
                           with_bound=False)
    assert 0.0 <= record.metrics["peak_memory_mb"] < 20.0


def test_peak_memory_is_never_negative_and_released_memory_does_not_count() -> None:
    block = np.ones(BLOCK // 8)
    with memory.PeakMemory() as measured:
        del block  # memory freed inside the block lowers the RSS: the rise is 0, not negative
    assert measured.peak_mb == pytest.approx(0.0, abs=5.0) and measured.peak_mb >= 0.0
