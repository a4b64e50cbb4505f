"""``slac simulate SCENARIO --seed S --out DIR``: write a simulated recording to a directory."""

from __future__ import annotations

import argparse

from slacbench.core.notice import announce_if_slow
from slacbench.core.recording import check_recording_folder, save_recording
from slacbench.datasets.sources import IMAGES_SUFFIX, SourceError, SourceSpec
from slacbench.eval.commands import EXIT_OK, seed_value


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("simulate", help="simulate a scenario into a recording directory",
                       description="Simulate a built-in scenario (by name) or a scenario TOML "
                                   "file and save the recording (recording.json + arrays.npz); "
                                   "the suffix +images takes detections from rendered images.")
    p.add_argument("scenario", help="built-in scenario name or path to a TOML file")
    p.add_argument("--seed", type=seed_value, default=0,
                   help="random seed, a non-negative integer (default 0)")
    p.add_argument("--out", required=True,
                   help="output directory: new, empty, or an earlier recording (replaced whole)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the scenario file may not lie inside --out (replacing --out would delete it)
    inputs = (args.scenario, args.scenario.strip().removesuffix(IMAGES_SUFFIX))
    check_recording_folder(args.out, inputs)  # refused before simulating, not after
    spec = SourceSpec.parse(args.scenario)
    if not spec.simulated:
        raise SourceError(f"{args.scenario!r} is not a scenario (a recording directory or a real "
                          "data set is already a recording)")
    with announce_if_slow(f"simulating {spec.label} (seed {args.seed}) ..."):
        rec = spec.load(args.seed)
    out = save_recording(rec, args.out, inputs=inputs)
    n_det = int(rec.cameras.detected.sum()) if rec.cameras is not None else 0
    print(f"wrote {out}: {rec.n_frames} frames, {rec.n_cameras} cameras, {n_det} detections")
    return EXIT_OK
