"""Monte Carlo localization on a known map with a planar laser, done as ROS/nav2 AMCL does it.

The paper compares its robot trajectory with laser MCL on a prebuilt map (Fox et al. 1999);
this is that reference. It follows AMCL (``nav2_amcl``: ``pf.c``, ``amcl_laser.cpp``,
``differential_motion_model.cpp``) step by step:

- The filter updates only after the odometry moved more than ``update_min_d`` (m, in x or y
  of the odometry frame) or turned more than ``update_min_a`` (rad) since the last update; the
  first scan always updates. Between updates the reported pose is the last estimate composed
  with the odometry since, as AMCL's map->odom transform does.
- Motion: AMCL's differential model with alpha1-alpha4 as *variance* coefficients, through
  :func:`slacbench.core.models.sample_motion` (``OdometryNoise(kind="alpha")``).
- Sensor: the likelihood-field model. For every ``step``-th beam (``step = (B - 1) //
  (max_beams - 1)``) below the max range, ``pz = z_hit exp(-d^2 / (2 sigma_hit^2)) + z_rand /
  range_max`` with d the distance from the beam end point to the nearest obstacle (capped at
  ``laser_likelihood_max_dist``; end points off the map get the cap); the particle weight is
  multiplied by ``1 + sum(pz^3)``, AMCL's ad hoc combination (not a product of pz).
- Resampling every ``resample_interval`` updates, by KLD-sampling: particles are drawn by
  weight (multinomial) into bins of 0.5 m x 0.5 m x 10 deg until the count exceeds
  ``ceil((k - 1) / (2 pf_err) (1 - 2/(9(k-1)) + sqrt(2/(9(k-1))) pf_z)^3)`` for k occupied
  bins, clipped to [min_particles, max_particles] (Fox's bound,
  :func:`slacbench.estimators.particles.kld_bound`). As in AMCL, ``pf_z`` enters the formula
  as it is (0.99), not as the normal quantile it is documented to be.
- Recovery (augmented MCL): ``w_slow`` and ``w_fast`` track the average weight with rates
  ``recovery_alpha_slow`` / ``recovery_alpha_fast``; resampling replaces each particle with a
  uniform free-space pose (a free cell of the map, drawn from the run's Generator) with
  probability ``max(0, 1 - w_fast / w_slow)``, and zeroes both averages when it injected any,
  as AMCL. Off by default (nav2's alphas are 0); the ``recovery`` preset turns it on with the
  values ROS amcl documents, alpha_slow 0.001 and alpha_fast 0.1.
- The estimate is the weighted mean of the heaviest cluster of particles (bins connected in
  x, y and yaw), as AMCL publishes; the covariance is that cluster's.

Deviations from AMCL, deliberately: world -> cell indices use ``floor((x - origin) / res)``
(AMCL rounds half a cell differently); the cluster statistics are recomputed after every
update (AMCL recomputes them on resampling only); bins wrap in yaw at +-pi.

Defaults are nav2's AMCL defaults (``nav2_params.yaml``): alpha1-4 0.2, min/max particles
500/2000, pf_err 0.05, pf_z 0.99, update_min_d 0.25 m, update_min_a 0.2 rad,
resample_interval 1, recovery alphas 0.0, z_hit 0.5, z_rand 0.5, sigma_hit 0.2 m,
max_beams 60, laser_likelihood_max_dist 2.0 m, laser_max_range 100 m, laser_min_range -1.
The initial particles are drawn from the recording's robot prior (AMCL's initial pose and
covariance), or uniformly over free space with ``global_localization``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from slacbench.core.models import (
    OdometryNoise,
    sample_motion,
    se2_between,
    se2_compose,
    wrap_angle,
)
from slacbench.core.occupancy import MapError, OccupancyGrid, load_map
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators.base import (
    ConfigError,
    EstimatorConfig,
    OnlineEstimator,
    Snapshot,
    UnsupportedRecordingError,
)
from slacbench.estimators.particles import kld_bound, occupied_bins, weighted_moments

FloatArray = NDArray[np.float64]

#: AMCL's kd-tree bin size for KLD-sampling and clustering: 0.5 m, 0.5 m, 10 deg.
BIN_SIZE = np.array([0.5, 0.5, math.radians(10.0)])
_YAW_BINS = int(round(2 * math.pi / BIN_SIZE[2]))


@dataclass(frozen=True)
class MCLConfig(EstimatorConfig):
    """AMCL's parameters, under nav2's names, with nav2's defaults (see the module docstring),
    each declared with its unit, bounds and doc. The defaults are the ``default`` preset;
    :meth:`presets` also holds ``recovery``.
    """

    min_particles: int = setting(500, low=1, doc="fewest particles KLD-sampling keeps")
    max_particles: int = setting(2000, low=1, doc="most particles, >= min_particles")
    pf_err: float = setting(0.05, unit="1", low=0, low_open=True,
                            doc="KLD-sampling's error bound")
    pf_z: float = setting(0.99, unit="1", low=0, low_open=True,
                          doc="KLD-sampling's z (entering Fox's formula as it is, as in AMCL)")
    alpha1: float = setting(0.2, unit="1", low=0,
                            doc="rotation variance from rotation (differential motion model)")
    alpha2: float = setting(0.2, unit="1", low=0, doc="rotation variance from translation")
    alpha3: float = setting(0.2, unit="1", low=0, doc="translation variance from translation")
    alpha4: float = setting(0.2, unit="1", low=0, doc="translation variance from rotation")
    update_min_d: float = setting(0.25, unit="m", low=0,
                                  doc="odometry travel (x or y) that triggers an update")
    update_min_a: float = setting(0.2, unit="rad", low=0,
                                  doc="odometry turn that triggers an update")
    resample_interval: int = setting(1, low=1, doc="updates between resamplings")
    recovery_alpha_slow: float = setting(
        0.0, unit="1", low=0, high=1,
        doc="rate of the slow average weight of augmented MCL (0: recovery off)")
    recovery_alpha_fast: float = setting(
        0.0, unit="1", low=0, high=1,
        doc="rate of the fast average weight of augmented MCL (0: recovery off)")
    z_hit: float = setting(0.5, unit="1", low=0, doc="weight of the likelihood field's hit term")
    z_rand: float = setting(0.5, unit="1", low=0, doc="weight of the random-reading term")
    sigma_hit: float = setting(0.2, unit="m", low=0, low_open=True,
                               doc="std of the hit term's Gaussian")
    max_beams: int = setting(60, low=2, doc="beams of a scan used per update")
    laser_likelihood_max_dist: float = setting(
        2.0, unit="m", low=0, low_open=True,
        doc="cap of the distance to the nearest obstacle (end points off the map get it)")
    laser_max_range: float = setting(
        100.0, unit="m", doc="largest range used, capped at the laser's own (<= 0: the laser's)")
    laser_min_range: float = setting(
        -1.0, unit="m", doc="smallest range used (below 0: from 0)")
    global_localization: bool = setting(
        False, doc="draw the initial particles uniformly over free space instead of from the "
        "robot prior")
    map_file: str = setting(
        "", doc="a map_server YAML to localize on instead of the recording's own map")

    @classmethod
    def presets(cls) -> Mapping[str, MCLConfig]:
        """``default`` (nav2's defaults, recovery off) and ``recovery`` (the same with ROS
        amcl's recovery_alpha_slow 0.001 and recovery_alpha_fast 0.1, for a robot that may be
        kidnapped)."""
        return PRESETS

    def _check(self) -> None:
        if self.max_particles < self.min_particles:
            raise ConfigError(f"need 1 <= min_particles <= max_particles, got "
                              f"{self.min_particles} > {self.max_particles}")
        if self.z_hit + self.z_rand <= 0:
            raise ConfigError("z_hit + z_rand must be positive")

    @property
    def odometry_noise(self) -> OdometryNoise:
        """The differential motion model's noise, for :func:`slacbench.core.models.sample_motion`."""
        return OdometryNoise(kind="alpha", alphas=(self.alpha1, self.alpha2, self.alpha3,
                                                   self.alpha4))


PRESETS: Mapping[str, MCLConfig] = MappingProxyType({
    "default": MCLConfig(),
    "recovery": MCLConfig(recovery_alpha_slow=0.001, recovery_alpha_fast=0.1),
})


# ----------------------------------------------------------------------------------------------
# Pure pieces: likelihood field, KLD limit, KLD resampling, clustering
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LikelihoodField:
    """Per-cell ``pz^3`` of the likelihood-field model on a map, ready for lookups.

    pz_cubed: ``(H, W)``; outside: the value for end points off the map; resolution (m) and
    origin ``(2,)`` (m) of the grid.
    """

    pz_cubed: FloatArray
    outside: float
    resolution: float
    origin: FloatArray

    @classmethod
    def build(cls, grid: OccupancyGrid, z_hit: float, z_rand: float, sigma_hit: float,
              max_dist: float, range_max: float) -> LikelihoodField:
        """AMCL's per-beam likelihood ``z_hit exp(-d^2 / (2 sigma^2)) + z_rand / range_max``
        on the distance field (d capped at max_dist, m), cubed."""
        dist = grid.distance_field(max_dist)
        rand = z_rand / range_max

        def pz(d: FloatArray | float) -> FloatArray:
            return np.asarray(z_hit * np.exp(-np.square(d) / (2.0 * sigma_hit**2)) + rand)

        return cls(pz_cubed=np.ascontiguousarray(pz(dist) ** 3),
                   outside=float(pz(max_dist) ** 3), resolution=grid.resolution,
                   origin=np.array(grid.origin[:2], dtype=float))

    def scan_weights(self, laser_poses: FloatArray, ranges: FloatArray,
                     bearings: FloatArray) -> FloatArray:
        """AMCL's ``1 + sum_beams pz^3`` for laser poses ``(N, 3)`` (m, rad), valid ranges
        ``(B,)`` (m) at bearings ``(B,)`` (rad, laser frame). Returns ``(N,)``.

        Compiled; :meth:`scan_weights_numpy` is the same computation in numpy."""
        poses = np.ascontiguousarray(laser_poses, dtype=float)
        r = np.ascontiguousarray(ranges, dtype=float)
        b = np.asarray(bearings, dtype=float)
        return _scan_weights_kernel(self.pz_cubed, self.outside, self.resolution,
                                    float(self.origin[0]), float(self.origin[1]), poses,
                                    np.ascontiguousarray(r * np.cos(b)),
                                    np.ascontiguousarray(r * np.sin(b)))

    def scan_weights_numpy(self, laser_poses: FloatArray, ranges: FloatArray,
                           bearings: FloatArray) -> FloatArray:
        """Reference form of :meth:`scan_weights` in plain numpy (same inputs and output)."""
        n = laser_poses.shape[0]
        if ranges.size == 0:
            return np.ones(n)
        c, s = np.cos(laser_poses[:, 2:3]), np.sin(laser_poses[:, 2:3])
        # End point = laser + r (cos(th + b), sin(th + b)), expanded so only (N,) trig is needed.
        rc = (ranges * np.cos(bearings))[None, :]
        rs = (ranges * np.sin(bearings))[None, :]
        inv = 1.0 / self.resolution
        gx = (laser_poses[:, 0:1] - self.origin[0] + c * rc - s * rs) * inv
        gy = (laser_poses[:, 1:2] - self.origin[1] + s * rc + c * rs) * inv
        h, w = self.pz_cubed.shape
        col = np.floor(gx).astype(np.int64)
        row = np.floor(gy).astype(np.int64)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        flat = np.where(inside, row * w + col, 0)
        pz3 = np.where(inside, self.pz_cubed.reshape(-1)[flat], self.outside)
        return np.asarray(1.0 + pz3.sum(axis=1))


@numba.njit(cache=True)
def _scan_weights_kernel(pz_cubed: FloatArray, outside: float, res: float, ox: float, oy: float,
                         poses: FloatArray, rc: FloatArray, rs: FloatArray) -> FloatArray:
    h, w = pz_cubed.shape
    n = poses.shape[0]
    out = np.empty(n)
    inv = 1.0 / res
    for i in range(n):
        c = math.cos(poses[i, 2])
        s = math.sin(poses[i, 2])
        px = poses[i, 0] - ox
        py = poses[i, 1] - oy
        total = 1.0
        for j in range(rc.shape[0]):
            col = int(math.floor((px + c * rc[j] - s * rs[j]) * inv))
            row = int(math.floor((py + s * rc[j] + c * rs[j]) * inv))
            if 0 <= col < w and 0 <= row < h:
                total += pz_cubed[row, col]
            else:
                total += outside
        out[i] = total
    return out


def kld_limit(k: NDArray[np.int64] | int, pf_err: float, pf_z: float, min_particles: int,
              max_particles: int) -> NDArray[np.int64]:
    """AMCL's ``pf_resample_limit``: particles needed for k occupied bins, clipped to
    ``[min_particles, max_particles]`` (k <= 1 gives max_particles, as in AMCL)."""
    # pf_z goes in where Fox's bound takes the normal quantile, as AMCL passes it.
    n = np.clip(np.ceil(kld_bound(k, pf_err, pf_z)), min_particles, max_particles)
    return np.where(np.asarray(k) <= 1, max_particles, n).astype(np.int64)


def bin_keys(poses: FloatArray) -> NDArray[np.int64]:
    """``(N, 3)`` integer bin indices of poses in AMCL's 0.5 m x 0.5 m x 10 deg bins (yaw in
    [0, 36))."""
    keys = np.floor(poses / BIN_SIZE).astype(np.int64)
    keys[:, 2] = np.mod(keys[:, 2], _YAW_BINS)
    return keys


def _packed(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    # One int per bin; 2^20 bins per axis is 500 km at 0.5 m, beyond any map.
    off = keys[:, :2] + (1 << 19)
    return np.asarray((off[:, 0] << 26) | (off[:, 1] << 6) | keys[:, 2])


def kld_resample(particles: FloatArray, weights: FloatArray, w_diff: float,
                 config: MCLConfig, random_poses: FreeSpaceSampler,
                 rng: np.random.Generator) -> FloatArray:
    """AMCL's ``pf_update_resample``: new particles ``(M, 3)`` drawn by weight (or, with
    probability w_diff, uniformly in free space) until KLD-sampling's count is reached.

    particles ``(N, 3)``, weights ``(N,)`` (any positive scale). M is in [min, max]_particles.
    """
    m_max = config.max_particles
    cdf = np.cumsum(weights)
    idx = np.searchsorted(cdf, rng.random(m_max) * cdf[-1], side="right")
    drawn = particles[np.minimum(idx, particles.shape[0] - 1)]  # fancy indexing: a new array
    if w_diff > 0:
        inject = rng.random(m_max) < w_diff
        if inject.any():
            drawn[inject] = random_poses.sample(int(inject.sum()), rng)
    # Running count of occupied bins after each draw, as AMCL's kd-tree leaf count.
    k = occupied_bins(_packed(bin_keys(drawn)))
    limit = kld_limit(k, config.pf_err, config.pf_z, config.min_particles, m_max)
    count = np.arange(1, m_max + 1)
    stop = np.flatnonzero(count > limit)
    n = int(count[stop[0]]) if stop.size else m_max
    return np.array(drawn[:n])


def cluster_labels(poses: FloatArray) -> tuple[NDArray[np.int64], int]:
    """Clusters of poses ``(N, 3)``: bins (as :func:`bin_keys`) connected through any of their
    26 neighbours, wrapping in yaw. Returns labels ``(N,)`` in ``0..K-1`` and K."""
    keys = bin_keys(poses)
    lo = keys[:, :2].min(axis=0)
    ij = keys[:, :2] - lo
    shape = (int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1, _YAW_BINS)
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1], keys[:, 2]] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    if n > 1:
        # Join clusters that touch across yaw = +-pi (bin 0 next to bin 35).
        parent = np.arange(n + 1)

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = int(parent[a])
            return a

        first, last = labels[:, :, 0], labels[:, :, -1]
        padded = np.pad(last, 1)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                other = padded[1 + di:1 + di + last.shape[0], 1 + dj:1 + dj + last.shape[1]]
                both = (first > 0) & (other > 0)
                for a, b in set(zip(first[both].tolist(), other[both].tolist(), strict=True)):
                    ra, rb = find(a), find(b)
                    if ra != rb:
                        parent[max(ra, rb)] = min(ra, rb)
        roots = np.array([find(i) for i in range(n + 1)])
        _, compact = np.unique(roots, return_inverse=True)
        labels = compact[labels]
        n = int(compact.max())
    per_particle = labels[ij[:, 0], ij[:, 1], keys[:, 2]] - 1
    return per_particle.astype(np.int64), int(n)


def best_cluster_estimate(poses: FloatArray,
                          weights: FloatArray) -> tuple[FloatArray, FloatArray, int]:
    """Weighted mean ``(3,)`` and covariance ``(3, 3)`` of the heaviest cluster of poses
    ``(N, 3)`` with weights ``(N,)``, and the number of clusters."""
    labels, n = cluster_labels(poses)
    mass = np.bincount(labels, weights=weights, minlength=n)
    sel = labels == int(np.argmax(mass))
    w = weights[sel]
    mean, cov = weighted_moments(poses[sel], w / w.sum(), (2,))
    # A floor keeps a one-bin cluster's covariance invertible.
    cov = cov + np.diag([1e-8, 1e-8, 1e-10])
    return mean, cov, n


@dataclass(frozen=True)
class FreeSpaceSampler:
    """Uniform poses over a map's free cells (cell centres, yaw uniform), as AMCL's
    ``uniformPoseGenerator``. centers: ``(F, 2)`` m."""

    centers: FloatArray

    @classmethod
    def of(cls, grid: OccupancyGrid) -> FreeSpaceSampler:
        rows, cols = np.nonzero(grid.free)
        return cls(centers=grid.cell_centers(rows, cols))

    def sample(self, n: int, rng: np.random.Generator) -> FloatArray:
        """``(n, 3)`` poses (m, m, rad)."""
        if self.centers.shape[0] == 0:
            raise MapError("the map has no free cells to place particles in")
        pick = self.centers[rng.integers(0, self.centers.shape[0], n)]
        return np.column_stack([pick, rng.uniform(-math.pi, math.pi, n)])


# ----------------------------------------------------------------------------------------------
# The estimator
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _MCLState:
    particles: FloatArray
    weights: FloatArray
    w_slow: float
    w_fast: float
    resample_count: int
    odom: FloatArray  # dead-reckoned odometry-frame pose now
    odom_at_update: FloatArray  # ... and at the last filter update
    estimate: FloatArray  # map pose at the last filter update
    estimate_cov: FloatArray
    n_clusters: int
    updated: bool
    injection: float  # probability of a free-space pose in the last resampling (0: none)
    field: LikelihoodField
    free_space: FreeSpaceSampler
    beams: NDArray[np.int64]
    range_min: float
    range_max: float
    recording: Recording


class MonteCarloLocalizer(OnlineEstimator[MCLConfig, _MCLState]):
    """Laser MCL on the recording's occupancy map, faithful to nav2 AMCL (module docstring).

    Uses the map, the laser and the odometry only (no cameras, no ranges); estimates the robot
    trajectory. Diagnostics: ``particles`` (count), ``filter_update`` (1 where the filter
    updated), ``clusters``, ``injection`` (the probability with which that frame's resampling
    drew each particle from free space: the recovery's ``1 - w_fast / w_slow``, 0 without).
    """

    name = "mcl"
    config_type = MCLConfig
    uses = ("odometry", "laser")

    def supports(self, recording: Recording) -> str | None:
        reason = super().supports(recording)
        if reason is not None:
            return reason
        if recording.laser is None:
            return "mcl needs laser scans; the recording has none"
        if recording.occupancy is None and not self.config.map_file:
            return "mcl needs an occupancy map of the environment; the recording has none"
        if recording.laser.angles.shape[0] < 2:
            return "mcl needs scans of at least two beams"
        return None

    def memory_needs(self, recording: Recording) -> dict[str, float]:
        """Adds the particle arrays: poses, laser poses, moved and resampled copies ``(N, 3)``
        and the weights, about 20 float64 per particle."""
        needs = super().memory_needs(recording)
        n = self.config.max_particles
        needs[f"max_particles={n} particles"] = 160.0 * n
        return needs

    def initialize(self, recording: Recording, rng: np.random.Generator) -> _MCLState:
        reason = self.supports(recording)
        if reason is not None:
            raise UnsupportedRecordingError(reason)
        cfg = self.config
        laser = recording.laser
        grid = load_map(cfg.map_file) if cfg.map_file else recording.occupancy
        assert laser is not None and grid is not None
        range_max = float(laser.max_range)
        if cfg.laser_max_range > 0:
            range_max = min(range_max, cfg.laser_max_range)
        n_beams = laser.angles.shape[0]
        step = max((n_beams - 1) // (cfg.max_beams - 1), 1)
        field = LikelihoodField.build(grid, cfg.z_hit, cfg.z_rand, cfg.sigma_hit,
                                      cfg.laser_likelihood_max_dist, range_max)
        free_space = FreeSpaceSampler.of(grid)
        n = cfg.max_particles
        if cfg.global_localization:
            particles = free_space.sample(n, rng)
        else:
            chol = np.linalg.cholesky(np.asarray(recording.prior.robot_cov))
            particles = recording.prior.robot_mean + rng.standard_normal((n, 3)) @ chol.T
            particles[:, 2] = wrap_angle(particles[:, 2])
        state = _MCLState(
            particles=particles, weights=np.full(n, 1.0 / n), w_slow=0.0, w_fast=0.0,
            resample_count=0, odom=np.zeros(3), odom_at_update=np.zeros(3),
            estimate=np.array(recording.prior.robot_mean, dtype=float),
            estimate_cov=np.array(recording.prior.robot_cov, dtype=float), n_clusters=1,
            updated=False, injection=0.0, field=field, free_space=free_space,
            beams=np.arange(0, n_beams, step), range_min=max(cfg.laser_min_range, 0.0),
            range_max=range_max, recording=recording)
        # AMCL always updates on the first scan.
        return self._update(state, 0, rng)

    def step(self, state: _MCLState, k: int, recording: Recording,
             rng: np.random.Generator) -> _MCLState:
        odom = se2_compose(state.odom, recording.odometry[k])
        delta = odom - state.odom_at_update
        moved = (abs(delta[0]) > self.config.update_min_d or abs(delta[1]) > self.config.update_min_d
                 or abs(float(wrap_angle(delta[2]))) > self.config.update_min_a)
        nxt = replace(state, odom=odom, updated=False, injection=0.0)
        if not moved:
            return nxt
        increment = se2_between(state.odom_at_update, odom)
        moved_particles = sample_motion(state.particles, increment, self.config.odometry_noise, rng)
        nxt = replace(nxt, particles=moved_particles, odom_at_update=odom)
        return self._update(nxt, k, rng)

    def _update(self, state: _MCLState, k: int, rng: np.random.Generator) -> _MCLState:
        """Sensor update with scan k, then (every resample_interval updates) KLD resampling."""
        cfg = self.config
        laser = state.recording.laser
        assert laser is not None
        raw = laser.ranges[k, state.beams]
        bearings = laser.angles[state.beams]
        # As AMCL: readings at or below the minimum count as max range; max range is skipped.
        valid = np.isfinite(raw) & (raw > state.range_min) & (raw < state.range_max)
        laser_poses = se2_compose(state.particles, laser.mount)
        weights = state.weights * state.field.scan_weights(laser_poses, raw[valid], bearings[valid])
        total = float(weights.sum())
        w_slow, w_fast = state.w_slow, state.w_fast
        if total > 0:
            w_avg = total / weights.shape[0]
            weights = weights / total
            w_slow = w_avg if w_slow == 0.0 else w_slow + cfg.recovery_alpha_slow * (w_avg - w_slow)
            w_fast = w_avg if w_fast == 0.0 else w_fast + cfg.recovery_alpha_fast * (w_avg - w_fast)
        else:
            weights = np.full(weights.shape[0], 1.0 / weights.shape[0])
        particles = state.particles
        count = state.resample_count + 1
        w_diff = 0.0
        if count % cfg.resample_interval == 0:
            w_diff = max(0.0, 1.0 - w_fast / w_slow) if w_slow > 0 else 0.0
            particles = kld_resample(particles, weights, w_diff, cfg, state.free_space, rng)
            weights = np.full(particles.shape[0], 1.0 / particles.shape[0])
            if w_diff > 0:
                w_slow = w_fast = 0.0
        mean, cov, n_clusters = best_cluster_estimate(particles, weights)
        return replace(state, particles=particles, weights=weights, w_slow=w_slow,
                              w_fast=w_fast, resample_count=count, estimate=mean,
                              estimate_cov=cov, n_clusters=n_clusters, updated=True,
                              injection=w_diff)

    def snapshot(self, state: _MCLState) -> Snapshot:
        since = se2_between(state.odom_at_update, state.odom)
        pose = se2_compose(state.estimate, since)
        return Snapshot(robot=np.asarray(pose, dtype=float), robot_cov=state.estimate_cov.copy(),
                        diagnostics={"particles": float(state.particles.shape[0]),
                                     "filter_update": float(state.updated),
                                     "clusters": float(state.n_clusters),
                                     "injection": state.injection})
