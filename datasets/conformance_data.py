"""Regenerates the small recordings the public conformance suite runs on.

:mod:`slacbench.estimators.testing` ships them as package data of ``slacbench.estimators``
(``estimators/conformance/``), since estimators do not import the simulator. They are simulated
here, from built-in scenarios and fixed seeds, and written with
:func:`slacbench.core.recording.save_recording`::

    python -m slacbench.datasets.conformance_data estimators/conformance

A test checks that the shipped copies equal what :func:`conformance_recordings` gives today.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from slacbench.core.recording import Recording, save_recording
from slacbench.datasets.scenario import Scenario, load_scenario
from slacbench.datasets.simulator import simulate

#: Recording name -> (scenario, seed, first frame, end frame, cameras kept (None: all)).
CONFORMANCE_SOURCES: dict[str, tuple[str, int, int, int, int | None]] = {
    # 40 frames of tiny-2cam: two cameras, laser scans and the occupancy map.
    "camera": ("tiny-2cam", 7, 0, 40, None),
    # 60 frames of the range-only beacons-4: four beacons, one unknown range scale/offset.
    "range": ("beacons-4", 7, 0, 60, None),
    # 15 frames of ceiling-4cam's first two cameras: tilted 6-DOF ceiling cameras behind
    # distorting lenses (two keep the joint SIR's 15 states affordable at its default size).
    "camera6": ("ceiling-4cam", 7, 0, 15, 2),
}


def _scenario(name: str, n_cameras: int | None) -> Scenario:
    scenario = load_scenario(name)
    if n_cameras is None:
        return scenario
    return dataclasses.replace(scenario, cameras=dataclasses.replace(
        scenario.cameras, mounts=scenario.cameras.mounts[:n_cameras]))


def conformance_recordings() -> dict[str, Recording]:
    """The conformance recordings, simulated afresh, by name."""
    return {name: simulate(_scenario(scenario, cameras), seed).window(start, stop)
            for name, (scenario, seed, start, stop, cameras) in CONFORMANCE_SOURCES.items()}


def write_conformance_recordings(directory: str | Path) -> list[Path]:
    """Write every conformance recording into ``directory/<name>/``; returns those folders."""
    out = Path(directory)
    return [save_recording(rec, out / name) for name, rec in conformance_recordings().items()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m slacbench.datasets.conformance_data",
        description="Simulate the conformance suite's recordings into a folder "
                    "(the package's copy lives in estimators/conformance).")
    parser.add_argument("directory", help="folder to write <name>/recording.json and arrays.npz into")
    args = parser.parse_args(argv)
    for path in write_conformance_recordings(args.directory):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
