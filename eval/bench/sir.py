"""Benchmark of the SIR's cycle (predict, weight, resample, estimate) against peer implementations.

Table 1: ``sir`` runs the paper's sampling (random walk on the cameras every update, resampling
every update) through its own ``step`` and ``snapshot``, with systematic resampling and a fixed
count so every peer does the same work; the peers of :mod:`slacbench.eval.bench.peers` (numpy +
filterpy, Stone Soup, ``particles``) run the same model and cycle. All run in this process on
the same synthetic frame: n cameras on a circle of radius 4 m looking at the robot, every camera
detecting it; the callables are alternated call by call so that all see the same machine load.
The last column is the floor the paper's sampling sets: the time to draw its ``N (3 + 3n)``
standard normals in a compiled loop that does nothing else. Peak memory is measured in a child
process.

Table 2: where the joint state stops scaling. At the particle count of the ``default`` preset
(``SIRConfig().particles_max``), the time per update and the peak memory against the number of
cameras: the paper's cycle (one likelihood pass per update) and one stage of the ``default``
preset (resampled and moved by its joint Liu-West shrinkage, whose cost grows with the square
of the state's size); the ``default`` preset runs several such stages per update when it
tempers. Real time at 5 Hz is 200 ms per update.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import time
from collections.abc import Callable

import numba
import numpy as np

from slacbench.core import models
from slacbench.core.recording import CameraRig, GroundTruth, Prior, Recording
from slacbench.estimators.sir import SIRConfig, SIRParticleFilter, SIRState, sample_prior, walk_std
from slacbench.eval.bench.peers import (
    CycleModel,
    installed_peer_names,
    installed_peers,
    missing_peers,
)

PARTICLES = (20_000, 50_000, 200_000)
CAMERAS = (3, 5, 10)
REPEATS = 5


def bench_recording(n_cameras: int) -> Recording:
    """Two frames: the robot near the centre of a ring of n cameras that all see it."""
    angles = np.linspace(0.0, 2 * math.pi, n_cameras, endpoint=False)
    cams = np.column_stack([4 * np.cos(angles), 4 * np.sin(angles),
                            models.wrap_angle(angles + math.pi)])
    truth = np.array([[0.3, -0.2, 0.1], [0.38, -0.19, 0.12]])
    intr = models.CameraIntrinsics()
    heights = np.full(n_cameras, 1.0)
    det = np.empty((2, n_cameras, 2))
    rng = np.random.default_rng(0)
    for j in range(n_cameras):
        px, _, _ = models.project(truth, cams[j], intr, heights[j])
        det[:, j] = px + rng.normal(0, 2.0, (2, 2))
    rig = CameraRig(intrinsics=(intr,) * n_cameras, heights=heights,
                    pixel_cov=np.broadcast_to(np.eye(2) * 4.0, (n_cameras, 2, 2)).copy(),
                    detections=det, detected=np.ones((2, n_cameras), dtype=bool))
    cam_std = np.array([0.3, 0.3, math.radians(5.0)])
    prior = Prior(robot_mean=truth[0], robot_cov=np.diag([0.05, 0.05, 0.02]) ** 2,
                  camera_mean=cams, camera_cov=np.broadcast_to(np.diag(cam_std**2),
                                                               (n_cameras, 3, 3)).copy())
    return Recording(name=f"bench-{n_cameras}cam", timestamps=np.array([0.0, 0.2]),
                     odometry=models.relative_increments(truth),
                     odometry_noise=models.OdometryNoise(), prior=prior, cameras=rig,
                     ground_truth=GroundTruth(robot=truth, cameras=cams))


@numba.njit(cache=True)
def _draw_normals(rng: np.random.Generator, count: int) -> float:
    total = 0.0
    for _ in range(count):
        total += rng.standard_normal()
    return total


def normals_floor_ms(n: int, dim: int, repeats: int = REPEATS) -> float:
    """Median time (ms) to draw the ``n * dim`` standard normals one paper-sampling cycle needs
    (3 for the motion, 3 per camera for the walk), in a compiled loop, doing nothing else."""
    rng = np.random.default_rng(4)
    _draw_normals(rng, 10)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _draw_normals(rng, n * dim)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _paper_cycle_config(n: int, threads: int = 1) -> SIRConfig:
    return dataclasses.replace(SIRConfig.from_preset("paper"), particles_min=n, particles_max=n,
                               resampler="systematic", threads=threads)


def _default_stage_config(n: int) -> SIRConfig:
    """One stage of the ``default`` preset at a fixed count: no tempering, resampled and moved
    by the joint shrinkage at every update."""
    return dataclasses.replace(SIRConfig(), particles_min=n, particles_max=n, tempering_ess=0.0,
                               max_tempering_stages=1, resample_threshold=1.0)


CONFIGS: dict[str, Callable[[int], SIRConfig]] = {"paper": _paper_cycle_config,
                                                   "default-stage": _default_stage_config}


@dataclasses.dataclass(frozen=True)
class Timing:
    """Wall times (ms) of repeated calls: median, fastest and slowest."""

    median: float
    low: float
    high: float

    def spread(self) -> str:
        return f"{self.low:.1f}-{self.high:.1f}"


def time_alternating(callables: dict[str, Callable[[], object]], repeats: int,
                     slow_s: float = math.inf) -> dict[str, Timing]:
    """Wall times of ``repeats`` calls of each callable, alternated call by call after one
    warm-up each so that all see the same machine load; one call each when a warm-up took
    more than ``slow_s`` seconds."""
    for call in callables.values():
        t0 = time.perf_counter()
        call()
        if time.perf_counter() - t0 > slow_s:
            repeats = 1
    times: dict[str, list[float]] = {name: [] for name in callables}
    for _ in range(repeats):
        for name, call in callables.items():
            t0 = time.perf_counter()
            call()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return {name: Timing(float(np.median(t)), min(t), max(t)) for name, t in times.items()}


def _cycle_timer(rec: Recording, n: int, config: SIRConfig) -> Callable[[], object]:
    """One sir update (``step`` and ``snapshot``) at frame 1, every call from the same cloud."""
    filt = SIRParticleFilter(config)
    particles = sample_prior(rec, n, np.random.default_rng(1))
    state = SIRState(particles, np.full(n, -math.log(n)), rec.layout)
    rng = np.random.default_rng(2)

    def cycle() -> object:
        return filt.snapshot(filt.step(state, 1, rec, rng))

    return cycle


def peak_rss_mb(n: int, n_cameras: int, config: str = "paper",
                updates: int = 3) -> tuple[float, float, float]:
    """Peak RSS of a child process over ``updates`` sir updates at n particles
    (``CONFIGS[config]``), above its RSS before them.

    Returns (peak increase MB, particle array MB, baseline RSS MB). The child resets the
    kernel's high-water mark (``/proc/self/clear_refs``) after building the state, so imports
    and compilation do not count.
    """
    code = (
        "import numpy as np\n"
        "from slacbench.eval.bench.sir import bench_recording, _cycle_timer, CONFIGS\n"
        f"rec = bench_recording({n_cameras})\n"
        f"make = CONFIGS[{config!r}]\n"
        "warm = _cycle_timer(rec, 1000, make(1000))\n"
        "warm()\n"
        f"cycle = _cycle_timer(rec, {n}, make({n}))\n"
        "def status(key):\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith(key):\n"
        "            return int(line.split()[1])\n"
        "open('/proc/self/clear_refs', 'w').write('5')\n"
        "before = status('VmRSS:')\n"
        f"for _ in range({updates}): cycle()\n"
        "print(before, status('VmHWM:'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    before, peak = int(out[-2]), int(out[-1])
    array_mb = n * (3 + 3 * n_cameras) * 8 / 1e6
    return (peak - before) / 1024.0, array_mb, before / 1024.0


def peer_table() -> None:
    """Table 1: sir against every installed peer, particle counts x camera counts."""
    for line in missing_peers():
        print(line)
    names = installed_peer_names()
    threads = numba.get_num_threads()
    print(f"One cycle = predict + weight + resample + estimate; median of {REPEATS} cycles (ms), "
          "every implementation alternated call by call; x: the peer's time / sir's on one "
          f"thread (its default); sir x{threads}: with threads=0 ({threads} threads).")
    print()
    print(f"| particles | cameras | sir ms | sir range ms | sir x{threads} ms | "
          + " | ".join(f"{name} ms (x)" for name in names) + " | normal draws alone ms |")
    print("|---|---|---|---|---|" + "---|" * len(names) + "---|")
    for n_cameras in CAMERAS:
        rec = bench_recording(n_cameras)
        model = CycleModel(rec, walk_std(rec.layout, _paper_cycle_config(1000)))
        for n in PARTICLES:
            particles = sample_prior(rec, n, np.random.default_rng(1))
            calls: dict[str, Callable[[], object]] = {
                "sir": _cycle_timer(rec, n, _paper_cycle_config(n)),
                "sir threaded": _cycle_timer(rec, n, _paper_cycle_config(n, threads=0))}
            calls.update(installed_peers(model, particles, np.random.default_rng(3),
                                         REPEATS + 1))
            timed = time_alternating(calls, REPEATS)
            sir = timed["sir"]
            cells = " | ".join(f"{timed[name].median:.1f} ({timed[name].median / sir.median:.1f}x)"
                               for name in names)
            floor = normals_floor_ms(n, rec.layout.dim)
            print(f"| {n:,} | {n_cameras} | {sir.median:.1f} | {sir.spread()} | "
                  f"{timed['sir threaded'].median:.1f} | {cells} | {floor:.1f} |", flush=True)
            del calls, timed
    extra, array_mb, before = peak_rss_mb(200_000, 3)
    print()
    print(f"Peak RSS during 3 sir cycles at 200,000 particles x 3 cameras: {extra:.0f} MB above "
          f"the {before:.0f} MB before them; the particle array is {array_mb:.1f} MB, so the "
          f"cycle holds at most {extra / array_mb:.1f} extra copies' worth.")


#: Camera counts of table 2 and the update budget of real time at 5 Hz (ms).
SCALING_CAMERAS = (1, 3, 10, 24, 50, 100)
REALTIME_MS = 200.0
SCALING_REPEATS = 3
#: An update slower than this (s) is timed once (the 100-camera default stage takes ~10 s).
SCALING_SLOW_S = 2.0


def scaling_table() -> None:
    """Table 2: time per update and peak memory against the number of cameras."""
    n = SIRConfig().particles_max
    print(f"sir at {n:,} particles (the default preset's particles_max), median of "
          f"{SCALING_REPEATS} updates after a warm-up (one when an update takes over "
          f"{SCALING_SLOW_S:.0f} s); memory: peak RSS above the start during one update (child "
          f"process); real time at 5 Hz: {REALTIME_MS:.0f} ms per update.")
    print()
    print("| cameras | state size | paper cycle ms (range) | default stage ms (range) | "
          "paper peak MB | default stage peak MB | particle array MB | within 5 Hz |")
    print("|---|---|---|---|---|---|---|---|")
    for n_cameras in SCALING_CAMERAS:
        rec = bench_recording(n_cameras)
        timed = time_alternating({name: _cycle_timer(rec, n, make(n))
                                  for name, make in CONFIGS.items()}, SCALING_REPEATS,
                                 SCALING_SLOW_S)
        paper, stage = timed["paper"], timed["default-stage"]
        paper_mb, array_mb, _ = peak_rss_mb(n, n_cameras, "paper", updates=1)
        stage_mb, _, _ = peak_rss_mb(n, n_cameras, "default-stage", updates=1)
        verdict = ("yes" if stage.median <= REALTIME_MS else
                   "paper cycle only" if paper.median <= REALTIME_MS else "no")
        print(f"| {n_cameras} | {rec.layout.dim} | {paper.median:.1f} ({paper.spread()}) | "
              f"{stage.median:.1f} ({stage.spread()}) | {paper_mb:.0f} | {stage_mb:.0f} | "
              f"{array_mb:.1f} | {verdict} |", flush=True)


def main() -> None:
    print(f"numba threads: {numba.get_num_threads()} (NUMBA_NUM_THREADS to change)")
    print()
    peer_table()
    print()
    scaling_table()


if __name__ == "__main__":
    main()
