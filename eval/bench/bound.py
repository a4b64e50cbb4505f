"""Benchmark of :func:`slacbench.eval.bound.compute_bound`: time against cameras x frames.

Scenarios: the built-in paper room and 30 x 20 m halls with 1 to 100 wall cameras spread
evenly along the walls, driven on a lawnmower path at 0.5 m/s and 5 Hz (1,500 frames for
300 s, 3,000 for 600 s), plus the built-in building scenarios when they are installed.

Reference: the previous implementation (:func:`previous_compute_bound`, kept here only as
this benchmark's reference): the whole graph linearized through GTSAM's Python factors,
``gtsam.Marginals`` for the smoothing bound, an information-form recursion with a dense
inverse of ``[robot, sensors]`` after every update and a dense change of coordinates of every
update's joint sensor covariance, O(T s^4) for s sensor coordinates. It is run in the same
process where that stays affordable (up to the 24 cameras x 1,500 frames it needed about 50 s
for); the table quotes both times, the speed ratio and the largest relative difference of any
covariance entry (relative to ``sqrt(var_i var_j)``) and of the scalar bounds. The scalars'
difference is the reference's aligned ATE bound, a difference of two nearly equal traces
whose unpivoted sparse LU solve loses digits: against a dense inverse the reference is off
by up to 2e-8 there, the new bound by 1e-13 (``tests/unit/test_bound.py`` checks it).

Times are wall clock and process CPU time (CPU time adds up the BLAS threads, so it is what
one core would need; on a shared machine it is also the steadier of the two).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import gtsam
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import splu

from slacbench.core import models
from slacbench.datasets.scenario import builtin_scenarios, load_scenario, scenario_from_dict
from slacbench.datasets.simulator import simulate
from slacbench.estimators import gtsam_factors as gf
from slacbench.eval.bound import CramerRaoBound, centred_recording, compute_bound, gauge_alignment_map

if TYPE_CHECKING:
    from slacbench.core.recording import Recording
    from slacbench.datasets.scenario import Scenario

FloatArray = NDArray[np.float64]

# ----------------------------------------------------------------------------------------------
# The reference: the previous implementation
# ----------------------------------------------------------------------------------------------


def _aligned_blocks(joint: FloatArray, positions: FloatArray, d: int) -> FloatArray:
    """Per-sensor ``(k, d, d)`` blocks of ``M joint M^T``."""
    k = positions.shape[0]
    m = gauge_alignment_map(positions, with_yaw=(d == 3))
    if k < 2:
        return np.full((k, d, d), np.nan)
    full = m @ joint @ m.T
    return np.stack([full[d * j:d * j + d, d * j:d * j + d] for j in range(k)])


@dataclass(frozen=True)
class _Linearized:
    """Whitened Jacobian blocks of one factor: keys and ``(rows, dim)`` blocks."""

    keys: tuple[int, ...]
    blocks: tuple[FloatArray, ...]


def _key_dim(key: int) -> int:
    return 3 if chr(gtsam.Symbol(key).chr()) in "xc" else 2


def _blocks(factor: gtsam.GaussianFactor) -> _Linearized:
    a, _ = factor.jacobian()
    keys = tuple(int(k) for k in factor.keys())
    blocks, col = [], 0
    for key in keys:
        d = _key_dim(key)
        blocks.append(np.asarray(a[:, col:col + d]))
        col += d
    return _Linearized(keys, tuple(blocks))


def _static_layout(recording: Recording) -> tuple[dict[int, int], int]:
    """Offsets of sensor variables inside the static block: cameras, beacons, calibration."""
    offsets: dict[int, int] = {}
    pos = 0
    for j in range(recording.n_cameras):
        offsets[gf.camera_key(j)] = pos
        pos += 3
    for j in range(recording.n_beacons):
        offsets[gf.beacon_key(j)] = pos
        pos += 2
    for g in range(recording.prior.range_calibration_mean.shape[0]):
        offsets[gf.calibration_key(g)] = pos
        pos += 2
    return offsets, pos


def previous_compute_bound(recording: Recording) -> CramerRaoBound:
    """The bound as the previous implementation computed it: the whole graph linearized by GTSAM,
    ``gtsam.Marginals`` for the smoothing bound, a dense inverse per update for the filtering
    bound and a dense change of coordinates of every update's joint sensor covariance."""
    recording, at_prior = centred_recording(recording)
    values = gf.initial_values(recording, "truth")
    gt = recording.ground_truth
    assert gt is not None and gt.robot is not None
    truth_robot = np.asarray(gt.robot)
    truth_cams = np.asarray(gt.cameras) if recording.n_cameras else np.zeros((0, 3))
    truth_beacons = np.asarray(gt.beacons) if recording.n_beacons else np.zeros((0, 2))
    n_frames, n, m = recording.n_frames, recording.n_cameras, recording.n_beacons
    n_groups = recording.prior.range_calibration_mean.shape[0]

    # One nonlinear graph, linearized once: its Gaussian factors feed both gtsam.Marginals
    # and the per-update recursion.
    graph = gtsam.NonlinearFactorGraph()
    sizes = []
    for group in [gf.prior_factors(recording)] + [gf.frame_factors(recording, k)
                                                   for k in range(n_frames)]:
        for f in group:
            graph.add(f)
        sizes.append(len(group))
    linear = graph.linearize(values)
    lin_all = [_blocks(linear.at(i)) for i in range(linear.size())]
    bounds_ = np.cumsum([0] + sizes)
    priors = lin_all[bounds_[0]:bounds_[1]]
    per_frame = [lin_all[bounds_[k + 1]:bounds_[k + 2]] for k in range(n_frames)]

    # -- smoothing bound from the whole graph -----------------------------------------------
    marginals = gtsam.Marginals(linear, values)
    robot_cov = np.stack([
        models.tangent_cov_to_world(truth_robot[k], marginals.marginalCovariance(gf.robot_key(k)))
        for k in range(n_frames)])
    sensor_keys = ([gf.camera_key(j) for j in range(n)] + [gf.beacon_key(j) for j in range(m)]
                   + [gf.calibration_key(g) for g in range(n_groups)])
    offsets, s_dim = _static_layout(recording)
    to_world = _static_to_world(truth_cams, offsets, s_dim)
    if sensor_keys:
        joint = marginals.jointMarginalCovariance(sensor_keys)
        raw = np.block([[joint.at(a, b) for b in sensor_keys] for a in sensor_keys])
        static_cov = to_world @ raw @ to_world.T
    else:
        static_cov = np.zeros((0, 0))
    camera_cov, beacon_cov, cal_cov = _split_static(static_cov, n, m, n_groups)

    trace_xy = robot_cov[:, 0, 0] + robot_cov[:, 1, 1]
    ate_aligned = _aligned_ate_bound(recording, priors, per_frame, truth_robot, trace_xy)

    # -- filtering bound after every update --------------------------------------------------
    robot_filter, static_per_update = _filter_recursion(priors, per_frame, n_frames, offsets,
                                                         s_dim, truth_robot)
    static_per_update = np.einsum("ij,tjk,lk->til", to_world, static_per_update, to_world)
    cam_t = np.zeros((n_frames, n, 3, 3))
    cam_aligned_t = np.zeros((n_frames, n, 3, 3))
    beacon_t = np.zeros((n_frames, m, 2, 2))
    for k in range(n_frames):
        c_k, b_k, _ = _split_static(static_per_update[k], n, m, n_groups)
        cam_t[k], beacon_t[k] = c_k, b_k
        cam_aligned_t[k] = _aligned_blocks(static_per_update[k][:3 * n, :3 * n], truth_cams[:, :2], 3)

    return CramerRaoBound(
        robot_cov=robot_cov,
        robot_filter_cov=robot_filter,
        camera_cov=camera_cov,
        camera_cov_aligned=_aligned_blocks(static_cov[:3 * n, :3 * n], truth_cams[:, :2], 3),
        camera_cov_per_update=cam_t,
        camera_cov_aligned_per_update=cam_aligned_t,
        beacon_cov=beacon_cov,
        beacon_cov_aligned=_aligned_blocks(static_cov[3 * n:3 * n + 2 * m, 3 * n:3 * n + 2 * m],
                                           truth_beacons, 2),
        beacon_cov_per_update=beacon_t,
        calibration_cov=cal_cov,
        robot_ate_m=float(np.sqrt(np.mean(trace_xy))),
        robot_ate_aligned_m=ate_aligned,
        robot_heading_rad=float(np.sqrt(np.mean(robot_cov[:, 2, 2]))),
        linearized_at_prior=at_prior,
    )


def _static_to_world(truth_cams: FloatArray, offsets: dict[int, int], s_dim: int) -> FloatArray:
    """``(s, s)`` map of the static block from GTSAM tangents to additive world coordinates."""
    t = np.eye(s_dim)
    for j in range(truth_cams.shape[0]):
        o = offsets[gf.camera_key(j)]
        t[o:o + 3, o:o + 3] = models.pose_tangent_to_world(float(truth_cams[j, 2]))
    return t


def _split_static(cov: FloatArray, n: int, m: int,
                  n_groups: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    cams = np.array([cov[3 * j:3 * j + 3, 3 * j:3 * j + 3] for j in range(n)]).reshape(n, 3, 3)
    b0 = 3 * n
    beacons = np.array([cov[b0 + 2 * j:b0 + 2 * j + 2, b0 + 2 * j:b0 + 2 * j + 2]
                        for j in range(m)]).reshape(m, 2, 2)
    c0 = b0 + 2 * m
    cal = np.array([cov[c0 + 2 * g:c0 + 2 * g + 2, c0 + 2 * g:c0 + 2 * g + 2]
                    for g in range(n_groups)]).reshape(n_groups, 2, 2)
    return cams, beacons, cal


def _filter_recursion(
    priors: list[_Linearized], per_frame: list[list[_Linearized]], n_frames: int,
    offsets: dict[int, int], s_dim: int, truth_robot: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Information of frames 0..k on ``[robot_k (3), sensors (s)]`` for every k.

    Returns the filtered robot covariance ``(T, 3, 3)`` (world) and the sensors' joint
    covariance ``(T, s, s)`` (GTSAM tangent coordinates).
    """
    dim = 3 + s_dim
    robot_out = np.zeros((n_frames, 3, 3))
    static_out = np.zeros((n_frames, s_dim, s_dim))

    def add(info: FloatArray, lin: _Linearized, k: int, prev: int | None) -> None:
        # Columns: current robot 0..2, sensors 3..3+s, previous robot (when present) at the end.
        rows = lin.blocks[0].shape[0]
        a = np.zeros((rows, info.shape[0]))
        for key, block in zip(lin.keys, lin.blocks, strict=True):
            if key == gf.robot_key(k):
                a[:, 0:3] = block
            elif prev is not None and key == gf.robot_key(prev):
                a[:, dim:dim + 3] = block
            else:
                o = 3 + offsets[key]
                a[:, o:o + block.shape[1]] = block
        info += a.T @ a

    info = np.zeros((dim, dim))
    for lin in priors:
        add(info, lin, 0, None)
    for k in range(n_frames):
        if k > 0:
            # Augment with the previous pose at the end, then marginalize it out.
            aug = np.zeros((dim + 3, dim + 3))
            aug[3:dim, 3:dim] = info[3:, 3:]
            aug[dim:, dim:] = info[:3, :3]
            aug[dim:, 3:dim] = info[:3, 3:]
            aug[3:dim, dim:] = info[3:, :3]
            for lin in per_frame[k]:
                if gf.robot_key(k - 1) in lin.keys:
                    add(aug, lin, k, k - 1)
            keep, old = aug[:dim, :dim], aug[dim:, dim:]
            cross = aug[:dim, dim:]
            info = keep - cross @ np.linalg.solve(old, cross.T)
            info = 0.5 * (info + info.T)
        for lin in per_frame[k]:
            if k == 0 or gf.robot_key(k - 1) not in lin.keys:
                add(info, lin, k, None)
        cov = np.linalg.inv(info)
        robot_out[k] = models.tangent_cov_to_world(truth_robot[k], cov[:3, :3])
        static_out[k] = 0.5 * (cov[3:, 3:] + cov[3:, 3:].T)
    return robot_out, static_out


def _aligned_ate_bound(recording: Recording, priors: list[_Linearized],
                       per_frame: list[list[_Linearized]], truth_robot: FloatArray,
                       trace_xy: FloatArray) -> float:
    """Bound on the SE(2)-aligned ATE: ``sqrt((tr S_qq - tr((G^T G)^-1 G^T S_qq G)) / T)``.

    S_qq is the joint covariance of all robot positions; ``G^T S_qq G`` needs only three
    solves with the sparse information matrix of the whole problem.
    """
    n_frames = recording.n_frames
    if n_frames < 2:
        return float("nan")
    offsets, s_dim = _static_layout(recording)
    dim = 3 * n_frames + s_dim

    def column(key: int) -> int:
        if chr(gtsam.Symbol(key).chr()) == "x":
            return 3 * int(gtsam.Symbol(key).index())
        return 3 * n_frames + offsets[key]

    rows_i, cols_i, vals = [], [], []
    row = 0
    for lin in priors + [f for frame in per_frame for f in frame]:
        r = lin.blocks[0].shape[0]
        for key, block in zip(lin.keys, lin.blocks, strict=True):
            d = block.shape[1]
            rows_i.append(np.repeat(np.arange(row, row + r), d))
            cols_i.append(np.tile(np.arange(column(key), column(key) + d), r))
            vals.append(block.ravel())
        row += r
    a = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows_i), np.concatenate(cols_i))),
                      shape=(row, dim))
    info = (a.T @ a).tocsc()
    # Functionals G^T dq in world coordinates, pulled back to GTSAM's tangent per pose.
    c = truth_robot[:, :2] - truth_robot[:, :2].mean(axis=0)
    g_world = np.zeros((n_frames, 2, 3))
    g_world[:, 0, 0] = 1.0
    g_world[:, 1, 1] = 1.0
    g_world[:, 0, 2] = -c[:, 1]
    g_world[:, 1, 2] = c[:, 0]
    rhs = np.zeros((dim, 3))
    for k in range(n_frames):
        t = models.pose_tangent_to_world(float(truth_robot[k, 2]))[:2, :]  # (2, 3): d_world_xy / d_xi
        rhs[3 * k:3 * k + 3] = t.T @ g_world[k]
    # Robot poses come in time order and sensors last, so the natural ordering of this
    # block-tridiagonal-plus-arrow matrix has almost no fill-in; SPD needs no pivoting.
    sol = splu(info, permc_spec="NATURAL", diag_pivot_thresh=0.0,
               options={"SymmetricMode": True}).solve(rhs)
    gsg = rhs.T @ sol
    gtg = np.einsum("kij,kil->jl", g_world, g_world)
    explained = float(np.trace(np.linalg.solve(gtg, gsg)))
    return float(np.sqrt(max(float(np.sum(trace_xy)) - explained, 0.0) / n_frames))




# ----------------------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------------------

#: The reference's cost grows as T s^4; it runs up to this many cameras^4 x frames (the
#: 24 cameras x 1,500 frames case, about 50 s).
_REFERENCE_BUDGET = 24**4 * 1501


#: The scalar bounds; the rest of a bound's fields are covariances.
_SCALARS = ("robot_ate_m", "robot_ate_aligned_m", "robot_heading_rad")


def hall_scenario(n_cameras: int, duration_s: float) -> Scenario:
    """A 30 x 20 m hall with ``n_cameras`` wall cameras at even spacing along the walls, each
    facing into the room, turned by up to 20 deg so that views differ; a lawnmower drive at
    0.5 m/s and 5 Hz for ``duration_s`` s."""
    width, depth = 30.0, 20.0
    perimeter = 2.0 * (width + depth)
    mounts = []
    for i in range(n_cameras):
        s = (i + 0.5) * perimeter / n_cameras  # arc length along the walls, anticlockwise
        if s < width:
            x, y, yaw = s, 0.0, 90.0
        elif s < width + depth:
            x, y, yaw = width, s - width, 180.0
        elif s < 2.0 * width + depth:
            x, y, yaw = 2.0 * width + depth - s, depth, -90.0
        else:
            x, y, yaw = 0.0, perimeter - s, 0.0
        mounts.append({"x": x, "y": y, "yaw_deg": yaw + 20.0 * float(np.sin(1.7 * i)),
                       "mount_height": 1.3})
    return scenario_from_dict({
        "name": f"hall-{n_cameras}cam-{duration_s:g}s",
        "room": {"width": width, "depth": depth, "wall_height": 3.0},
        "robot": {"path": "lawnmower", "speed": 0.5, "duration": duration_s, "rate": 5.0,
                  "margin": 1.8, "lane_spacing": 2.0},
        "cameras": {"pixel_sigma": 2.0, "miss_probability": 0.05, "mounts": mounts},
    })


def relative_differences(a: CramerRaoBound, b: CramerRaoBound) -> dict[str, float]:
    """Largest difference per field between two bounds: covariance entries relative to
    ``sqrt(var_i var_j)`` of ``a``, scalars relative to ``a``; inf where shapes or NaN
    entries differ."""
    out: dict[str, float] = {}
    for f in fields(a):
        x = np.asarray(getattr(a, f.name))
        y = np.asarray(getattr(b, f.name))
        if x.dtype.kind != "f" or x.size == 0:
            continue
        if x.shape != y.shape or not np.array_equal(np.isnan(x), np.isnan(y)):
            out[f.name] = float("inf")
            continue
        if x.ndim >= 2:
            var = np.abs(np.diagonal(x, axis1=-2, axis2=-1))
            scale = np.sqrt(var[..., :, None] * var[..., None, :])
        else:
            scale = np.abs(x)
        finite = ~np.isnan(x)
        rel = np.abs(x - y)[finite] / scale[finite]
        out[f.name] = float(np.max(rel)) if rel.size else 0.0
    return out


@dataclass(frozen=True)
class _Timed:
    bound: CramerRaoBound
    wall_s: float
    cpu_s: float


def _timed(fn: Any, recording: Recording) -> _Timed:
    wall, cpu = time.perf_counter(), time.process_time()
    bound = fn(recording)
    return _Timed(bound, time.perf_counter() - wall, time.process_time() - cpu)


def main() -> None:
    cases: list[tuple[str, Scenario]] = [("paper-3cam", load_scenario("paper-3cam"))]
    cases += [(f"hall, {duration:g} s", hall_scenario(n, duration))
              for n, duration in ((1, 300.0), (3, 300.0), (10, 300.0), (24, 300.0),
                                  (50, 600.0), (100, 300.0), (100, 600.0))]
    cases += [(name, load_scenario(name)) for name in ("building-24cam", "building-100cam")
              if name in builtin_scenarios()]
    print("| scenario | cameras | frames | detections | bound wall (s) | bound CPU (s) "
          "| previous wall (s) | previous CPU (s) | speed ratio (CPU) "
          "| max rel. diff, covariances | max rel. diff, scalars |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for label, scenario in cases:
        rec = simulate(scenario, seed=0)
        ours = _timed(compute_bound, rec)
        detections = int(rec.cameras.detected.sum()) if rec.cameras is not None else 0
        row = (f"| {label} | {rec.n_cameras} | {rec.n_frames} | {detections} "
               f"| {ours.wall_s:.2f} | {ours.cpu_s:.2f} ")
        if rec.n_cameras**4 * rec.n_frames <= _REFERENCE_BUDGET:
            ref = _timed(previous_compute_bound, rec)
            diff = relative_differences(ref.bound, ours.bound)
            scalars = max(diff.pop(name) for name in _SCALARS)
            row += (f"| {ref.wall_s:.2f} | {ref.cpu_s:.2f} | {ref.cpu_s / ours.cpu_s:.0f}x "
                    f"| {max(diff.values()):.1e} | {scalars:.1e} |")
        else:
            row += "| - | - | - | - | - |"
        print(row, flush=True)


if __name__ == "__main__":
    main()
