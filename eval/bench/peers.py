"""Peers of the SIR's paper-sampling cycle: the same model and cycle, written with other tools.

One cycle is: move every particle by the odometry model and a random walk on every camera
(:func:`slacbench.core.models.sample_motion` plus Gaussian steps of the paper preset's walk
size), weigh it by every camera's pixel likelihood
(:func:`slacbench.core.models.cameras_log_likelihood`), resample systematically, and estimate
the weighted mean with circular means at the angles (eq. 17). Each peer wraps exactly those
model functions into its own library's particle filter and runs it in this process:

- ``numpy + filterpy``: the straightforward numpy cycle with
  ``filterpy.monte_carlo.systematic_resample``;
- ``Stone Soup`` (``stonesoup``): its ``ParticlePredictor`` with a ``TransitionModel`` and its
  ``ParticleUpdater`` with a ``MeasurementModel`` that wrap the model functions, and its
  ``SystematicResampler``; each cycle's posterior is the next cycle's prior (its predictor
  caches predictions of the same prior and time);
- ``particles``: its bootstrap filter (``state_space_models.Bootstrap`` of a
  ``StateSpaceModel`` whose transition and observation laws wrap the model functions) driven
  by ``SMC`` with systematic resampling at every step (``ESSrmin=1``) and a ``Moments``
  collector computing the estimate. One ``next(smc)`` is one cycle.

The two libraries are the optional ``bench`` extra (``pip install -e '.[bench]'``); a peer
whose package is missing is skipped with one line. Stone Soup's and filterpy's resamplers and
``particles``'s draw their uniforms from numpy's global random state (their interface takes no
Generator); everything the model draws comes from the explicit Generator.
"""

from __future__ import annotations

import datetime
import importlib.util
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slacbench.core import models
from slacbench.core.recording import Recording

FloatArray = NDArray[np.float64]
Cycle = Callable[[], FloatArray]  # one cycle; returns its estimate (D,)

#: The frame every cycle weighs (frame 1: the first with an odometry increment).
FRAME = 1


@dataclass(frozen=True)
class CycleModel:
    """The model of one cycle: the recording's frame ``FRAME``, and the walk std
    ``(D - 3,)`` (m, rad) on the static columns."""

    recording: Recording
    walk: FloatArray

    def move(self, particles: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Predicted particles ``(N, D)`` from ``(N, D)``: odometry, then the walk."""
        p = particles.copy()
        rec = self.recording
        p[:, :3] = models.sample_motion(p[:, :3], rec.odometry[FRAME], rec.odometry_noise, rng)
        p[:, 3:] += rng.normal(0.0, 1.0, (p.shape[0], p.shape[1] - 3)) * self.walk
        return p

    def log_likelihood(self, particles: FloatArray) -> FloatArray:
        """Every camera's pixel log-likelihood summed, ``(N,)``."""
        rig = self.recording.cameras
        assert rig is not None
        n = particles.shape[0]
        c = self.recording.n_cameras
        cams = particles[:, 3:3 + 3 * c].reshape(n, c, 3)
        return models.cameras_log_likelihood(particles[:, :3], cams, rig.detections[FRAME],
                                             rig.detected[FRAME], rig.intrinsics, rig.heights,
                                             rig.pixel_cov)

    def estimate(self, particles: FloatArray, weights: FloatArray) -> FloatArray:
        """Weighted mean ``(D,)`` of particles ``(N, D)``, circular at the angle columns."""
        est = np.average(particles, axis=0, weights=weights)
        for j in self.recording.layout.angle_indices:
            est[j] = math.atan2(np.average(np.sin(particles[:, j]), weights=weights),
                                np.average(np.cos(particles[:, j]), weights=weights))
        return est


def numpy_filterpy_cycle(model: CycleModel, particles: FloatArray,
                         rng: np.random.Generator) -> Cycle:
    """The straightforward numpy cycle from ``particles`` ``(N, D)``, every call from the same
    cloud."""
    from filterpy.monte_carlo import systematic_resample

    def cycle() -> FloatArray:
        p = model.move(particles, rng)
        ll = model.log_likelihood(p)
        w = np.exp(ll - ll.max())
        w /= w.sum()
        resampled = p[systematic_resample(w)]
        return model.estimate(resampled, np.full(resampled.shape[0], 1.0 / resampled.shape[0]))

    return cycle


def stonesoup_cycle(model: CycleModel, particles: FloatArray,
                    rng: np.random.Generator) -> Cycle:
    """Stone Soup's predictor, updater and systematic resampler (needs ``stonesoup``)."""
    from stonesoup.base import Property
    from stonesoup.models.measurement.base import MeasurementModel
    from stonesoup.models.transition.base import TransitionModel
    from stonesoup.predictor.particle import ParticlePredictor
    from stonesoup.resampler.particle import SystematicResampler
    from stonesoup.types.array import StateVector, StateVectors
    from stonesoup.types.detection import Detection
    from stonesoup.types.hypothesis import SingleHypothesis
    from stonesoup.types.state import ParticleState
    from stonesoup.updater.particle import ParticleUpdater

    # Stone Soup stores a particle cloud as (D, N) columns; the model works on (N, D) rows.
    class OdometryWalk(TransitionModel):  # type: ignore[misc]
        """The cycle's motion: odometry and the walk on the static parameters."""

        cycle: CycleModel = Property(doc="the cycle's model")
        generator: np.random.Generator = Property(doc="random numbers of the motion")

        @property
        def ndim_state(self) -> int:
            return int(self.cycle.recording.layout.dim)

        def function(self, state, noise=False, **kwargs):  # type: ignore[no-untyped-def]
            rows = np.asarray(state.state_vector).T
            return StateVectors(self.cycle.move(rows, self.generator).T)

        def rvs(self, num_samples=1, **kwargs):  # type: ignore[no-untyped-def]
            raise NotImplementedError("the bootstrap cycle draws inside function()")

        def pdf(self, state1, state2, **kwargs):  # type: ignore[no-untyped-def]
            raise NotImplementedError("the bootstrap cycle needs no transition density")

    class Pixels(MeasurementModel):  # type: ignore[misc]
        """Every camera's detected pixel; logpdf is the summed pixel log-likelihood."""

        cycle: CycleModel = Property(doc="the cycle's model")

        @property
        def ndim_meas(self) -> int:
            return 2 * int(self.cycle.recording.n_cameras)

        def function(self, state, noise=False, **kwargs):  # type: ignore[no-untyped-def]
            rows = np.asarray(state.state_vector).T
            rig = self.cycle.recording.cameras
            assert rig is not None
            pixels = [models.project(rows[:, :3], rows[:, 3 + 3 * k: 6 + 3 * k],
                                     rig.intrinsics[k], rig.heights[k])[0]
                      for k in range(self.cycle.recording.n_cameras)]
            return StateVectors(np.concatenate(pixels, axis=1).T)

        def logpdf(self, state1, state2, **kwargs):  # type: ignore[no-untyped-def]
            return self.cycle.log_likelihood(np.asarray(state2.state_vector).T)

        def pdf(self, state1, state2, **kwargs):  # type: ignore[no-untyped-def]
            return np.exp(self.logpdf(state1, state2))

        def rvs(self, num_samples=1, **kwargs):  # type: ignore[no-untyped-def]
            raise NotImplementedError("the bootstrap cycle needs no measurement draws")

    rec = model.recording
    rig = rec.cameras
    assert rig is not None
    d = rec.layout.dim
    pixels = Pixels(cycle=model, ndim_state=d, mapping=tuple(range(d)))
    predictor = ParticlePredictor(OdometryWalk(cycle=model, generator=rng))
    updater = ParticleUpdater(pixels, resampler=SystematicResampler())
    start = datetime.datetime(2000, 1, 1)
    step = datetime.timedelta(seconds=float(rec.timestamps[FRAME] - rec.timestamps[0]))
    n = particles.shape[0]
    posterior = [ParticleState(StateVectors(particles.T.copy()), log_weight=np.full(n, -math.log(n)),
                               timestamp=start)]

    def cycle() -> FloatArray:
        prior = posterior[0]
        when = prior.timestamp + step
        detection = Detection(StateVector(rig.detections[FRAME].ravel()), timestamp=when,
                              measurement_model=pixels)
        prediction = predictor.predict(prior, timestamp=when)
        updated = updater.update(SingleHypothesis(prediction, detection))
        estimate = model.estimate(np.asarray(updated.state_vector).T, np.exp(updated.log_weight))
        # The posterior, without its chain of parents (each would keep a cloud alive), and
        # the predictor's class-wide cache of 128 predictions emptied for the same reason.
        posterior[0] = ParticleState(updated.state_vector, log_weight=updated.log_weight,
                                     timestamp=updated.timestamp)
        ParticlePredictor.predict.__wrapped__.cache_clear()
        return estimate

    return cycle


def particles_cycle(model: CycleModel, particles: FloatArray, rng: np.random.Generator,
                    cycles: int) -> Cycle:
    """The ``particles`` package's bootstrap filter, ready for ``cycles`` calls (needs
    ``particles``)."""
    import particles as smc_lib
    from particles import collectors, distributions, state_space_models

    d = model.recording.layout.dim
    start = particles

    class Cloud(distributions.ProbDist):  # type: ignore[misc]
        """X_0: the given cloud (the other peers' starting particles)."""

        dim = d

        def rvs(self, size=None):  # type: ignore[no-untyped-def]
            return start.copy()

    class Motion(distributions.ProbDist):  # type: ignore[misc]
        """X_t given X_{t-1} = xp: odometry and the walk."""

        dim = d

        def __init__(self, xp: FloatArray) -> None:
            self.xp = xp

        def rvs(self, size=None):  # type: ignore[no-untyped-def]
            return model.move(self.xp, rng)

    class Pixels(distributions.ProbDist):  # type: ignore[misc]
        """Y_t given X_t = x: logpdf is the summed pixel log-likelihood of each particle;
        time 0 (y None) is the starting cloud, which the other peers do not weigh either."""

        def __init__(self, x: FloatArray) -> None:
            self.x = x

        def logpdf(self, y):  # type: ignore[no-untyped-def]
            return np.zeros(self.x.shape[0]) if y is None else model.log_likelihood(self.x)

    class SLAC(state_space_models.StateSpaceModel):  # type: ignore[misc]
        def PX0(self):  # type: ignore[no-untyped-def]  # noqa: N802 (the package's names)
            return Cloud()

        def PX(self, t, xp):  # type: ignore[no-untyped-def]  # noqa: N802
            return Motion(xp)

        def PY(self, t, xp, x):  # type: ignore[no-untyped-def]  # noqa: N802
            return Pixels(x)

    rig = model.recording.cameras
    assert rig is not None
    data = [None] + [rig.detections[FRAME]] * cycles
    smc = smc_lib.SMC(fk=state_space_models.Bootstrap(ssm=SLAC(), data=data),
                      N=particles.shape[0], resampling="systematic", ESSrmin=1.0,
                      collect=[collectors.Moments(mom_func=lambda w, x: model.estimate(x, w))])
    next(smc)  # time 0: the starting cloud; every later step is one full cycle

    def cycle() -> FloatArray:
        next(smc)
        return np.asarray(smc.summaries.moments[-1])

    return cycle


#: Peer name -> (package needed, builder). Builders take (model, particles, rng, cycles).
PEERS: dict[str, tuple[str, Callable[[CycleModel, FloatArray, np.random.Generator, int], Cycle]]] = {
    "numpy + filterpy": ("filterpy", lambda m, p, r, c: numpy_filterpy_cycle(m, p, r)),
    "Stone Soup": ("stonesoup", lambda m, p, r, c: stonesoup_cycle(m, p, r)),
    "particles": ("particles", particles_cycle),
}


def installed_peer_names() -> list[str]:
    """The peers whose package is installed, in ``PEERS`` order."""
    return [name for name, (package, _) in PEERS.items()
            if importlib.util.find_spec(package) is not None]


def missing_peers() -> list[str]:
    """One line per peer whose package is not installed."""
    return [f"{name}: skipped, {package} is not installed (pip install -e '.[bench]')"
            for name, (package, _) in PEERS.items() if name not in installed_peer_names()]


def installed_peers(model: CycleModel, particles: FloatArray, rng: np.random.Generator,
                    cycles: int) -> dict[str, Cycle]:
    """The cycle of every installed peer from ``particles`` ``(N, D)``, each ready for
    ``cycles`` calls."""
    return {name: PEERS[name][1](model, particles, rng, cycles) for name in installed_peer_names()}
