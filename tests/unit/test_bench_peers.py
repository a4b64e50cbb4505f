"""The peer particle filters of the SIR bench run our model: their estimates after one cycle
agree with the SIR's, and a peer whose package is missing is skipped with one line."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from slacbench.estimators.sir import SIRParticleFilter, SIRState, walk_std
from slacbench.eval.bench import peers
from slacbench.eval.bench.sir import _paper_cycle_config, bench_recording


@pytest.mark.parametrize("name", list(peers.PEERS))
def test_peer_cycle_estimates_what_the_sir_estimates(name):
    package = peers.PEERS[name][0]
    if importlib.util.find_spec(package) is None:
        pytest.skip(f"{package} is not installed")
    rec = bench_recording(3)
    n = 20_000
    # A cloud a few pixels wide about the truth: its posterior keeps most particles effective,
    # so two implementations of the same cycle agree to their (small) Monte Carlo error.
    truth = np.concatenate([rec.ground_truth.robot[0], rec.ground_truth.cameras.ravel()])
    spread = np.concatenate([[0.01, 0.01, 0.005], np.tile([0.02, 0.02, 0.005], rec.n_cameras)])
    start = truth + np.random.default_rng(1).standard_normal((n, truth.size)) * spread
    model = peers.CycleModel(rec, walk_std(rec.layout, _paper_cycle_config(n)))
    got = peers.installed_peers(model, start, np.random.default_rng(3), 2)[name]()
    sir = SIRParticleFilter(_paper_cycle_config(n))
    state = SIRState(start, np.full(n, -math.log(n)), rec.layout)
    snap = sir.snapshot(sir.step(state, 1, rec, np.random.default_rng(4)))
    want = np.concatenate([snap.robot, snap.cameras.ravel()])
    assert got.shape == (rec.layout.dim,)
    np.testing.assert_allclose(got, want, rtol=0, atol=0.002)
    # Without the weighting the mean would be 8 mm away: agreeing means weighing the same.
    unweighted = model.move(start, np.random.default_rng(5)).mean(axis=0)
    assert np.abs(want - unweighted).max() > 0.005


def test_a_missing_peer_package_is_one_skip_line(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "stonesoup" else real(name, *a))
    # (the other peer may be missing too, on an install without the bench extra)
    lines = [line for line in peers.missing_peers() if line.startswith("Stone Soup")]
    assert lines == ["Stone Soup: skipped, stonesoup is not installed (pip install -e '.[bench]')"]
    assert "Stone Soup" not in peers.installed_peer_names()
