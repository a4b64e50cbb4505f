"""People on rendered images: the false-detection rate MOG2 gives, and the blobs it reports.

``python reports/figures/people_images_study.py [--scenario paper-3cam] [--seeds 0 1 2 3 4]
[--count 1 --presence 0.18 --visit-s 2]``

For every seed, simulates the scenario with ``[people]`` and renders it (``+images``) twice:
with the detector's default ``blob = "all"`` (the paper's centroid of every foreground pixel)
and with ``blob = "largest"``; the same seed without people, rendered, is the clean
reference. A detection is false when it lies more than 10 px from the robot's noise-free pixel
(:func:`~slacbench.datasets.image_pipeline.off_robot_rate`); the ideal-detection rate of the
same recordings (:func:`~slacbench.datasets.simulator.false_detection_rate`) is printed
beside. Blobs: how many MOG2 reports per camera frame (every frame, and the frames with a
person in the room), and how often the robot's own blob is among them (a blob within 10 px
of the robot's pixel in the camera frames where the clean run detected it there), which
bounds what data association can do.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from slacbench.datasets.detector import DetectionTrack, DetectorConfig
from slacbench.datasets.image_pipeline import (
    image_detections,
    image_rng,
    off_robot_rate,
    robot_pixels,
    simulated_motion,
)
from slacbench.datasets.scenario import PeopleConfig, load_scenario
from slacbench.datasets.simulator import false_detection_rate, simulate

TOLERANCE_PX = 10.0


def _blob_counts(track: DetectionTrack) -> np.ndarray:
    counts = np.zeros(track.detected.shape, dtype=int)
    assert track.blobs is not None
    np.add.at(counts, (track.blobs.frame, track.blobs.camera), 1)
    return counts


def _robot_among_blobs(track: DetectionTrack, pixels: np.ndarray, where: np.ndarray) -> float:
    """Fraction of the camera frames ``where`` with a blob within the tolerance of the robot."""
    assert track.blobs is not None
    b = track.blobs
    near = np.linalg.norm(b.pixel - pixels[b.frame, b.camera], axis=1) <= TOLERANCE_PX
    hit = np.zeros(track.detected.shape, dtype=bool)
    hit[b.frame[near], b.camera[near]] = True
    return float(hit[where].mean()) if where.any() else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-3cam")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--count", type=int, default=1)
    ap.add_argument("--presence", type=float, default=0.18)
    ap.add_argument("--visit-s", type=float, default=2.0)
    args = ap.parse_args()
    clean = load_scenario(args.scenario)
    crowded = dataclasses.replace(clean, people=PeopleConfig(
        count=args.count, presence=args.presence, visit_s=args.visit_s))
    rows = []
    for seed in args.seeds:
        start = time.perf_counter()
        rec, plain = simulate(crowded, seed), simulate(clean, seed)
        ideal = false_detection_rate(rec.cameras.detections, rec.cameras.detected,
                                     plain.cameras.detections)
        motion, _ = simulated_motion(rec, crowded)
        px, in_view = robot_pixels(rec, crowded, motion)
        px = np.where(in_view[..., None], px, np.nan)
        reference = image_detections(plain, clean, image_rng(seed))
        robot_seen = reference.detected & (
            np.linalg.norm(reference.pixels - px, axis=-1) <= TOLERANCE_PX)
        row = {"seed": seed, "ideal": ideal, "clean": off_robot_rate(reference, px)}
        occupied = np.repeat(motion.present.any(axis=0)[:, None], rec.n_cameras, axis=1)
        for blob in ("all", "largest"):
            config = dataclasses.replace(DetectorConfig.from_scenario(crowded), blob=blob)
            track = image_detections(rec, crowded, image_rng(seed), detector=config)
            row[blob] = off_robot_rate(track, px)
            row[f"{blob}_detected"] = float(track.detected.mean())
        counts = _blob_counts(track)
        row["blobs"] = float(counts.mean())
        row["blobs_occupied"] = float(counts[occupied].mean())
        row["max_blobs"] = int(counts.max())
        row["robot_in_blobs"] = _robot_among_blobs(track, px, robot_seen)
        row["robot_in_blobs_occupied"] = _robot_among_blobs(track, px, robot_seen & occupied)
        row["occupied"] = float(occupied[:, 0].mean())
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        print(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                       for k, v in row.items()), flush=True)
    keys = [k for k in rows[0] if k != "seed"]
    print("mean " + " ".join(f"{k}={np.mean([r[k] for r in rows]):.3f}" for k in keys))
    print("min  " + " ".join(f"{k}={np.min([r[k] for r in rows]):.3f}" for k in keys))
    print("max  " + " ".join(f"{k}={np.max([r[k] for r in rows]):.3f}" for k in keys))


if __name__ == "__main__":
    main()
