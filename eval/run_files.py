"""The files ``slac run`` writes from a run record (README, "Output files of slac run").

``metrics.json`` (every metric, estimator and config, seed, source, package versions, wall time
and timings; non-finite values are null), ``estimate_tum.txt`` and ``groundtruth_tum.txt``
(TUM trajectories), ``cameras.json`` (per camera prior, estimate, covariance, truth and height,
for 6-DOF cameras the lens too; per beacon prior, estimate, truth; range calibration),
``run.png`` (the room from above) and the run record itself (``run.json`` + ``run.npz``,
:mod:`slacbench.eval.run_record`).

An output folder holds one run's files: :func:`write_run_files` writes them all into a fresh
hidden folder beside ``out_dir`` and swaps it in whole (the earlier folder renamed away, the
new one renamed in, the earlier one deleted; :func:`slacbench.core.output.staged_folder`), so a
reused folder never keeps a file of an earlier run (a ``groundtruth_tum.txt`` of another source)
and an interrupted or failed write (a full disk) leaves the earlier run or nothing, never a mix.
Only a folder that is empty, or holds a run record (its ``run.json`` says ``"format":
"slacbench-run"``) and nothing else a run does not write (:data:`RUN_FOLDER`), is replaced; any
other existing folder or file is refused (:func:`check_output_folder`), so a mistyped ``--out``
never deletes a user's files.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from slacbench.core.output import (
    FolderKind,
    OutputError,
    check_apart,
    check_folder,
    naming,
    staged_folder,
    write_file,
    write_text,
)
from slacbench.core.recording import Recording, write_tum
from slacbench.eval.export import FILE_NAMES
from slacbench.eval.run_record import ARRAYS_FILE, FORMAT_NAME, RECORD_FILE, RunRecord

#: The file that marks a folder as a run's output folder (the run record's JSON half).
RUN_MARKER = RECORD_FILE
#: Written instead of the calibration exports when the estimate cannot be exported (a run
#: that diverged to NaN): one line saying why. The run's other files stand.
EXPORTS_SKIPPED = "exports_skipped.txt"
#: Every name a run writes into its folder; a run folder holding anything else is not replaced.
RUN_FILES = frozenset({RECORD_FILE, ARRAYS_FILE, "metrics.json", "estimate_tum.txt",
                       "groundtruth_tum.txt", "cameras.json", "run.png", EXPORTS_SKIPPED,
                       *FILE_NAMES.values()})

#: An output folder that is not one a run may replace (the core's output error).
OutputFolderError = OutputError


def _is_run_folder(folder: Path) -> bool:
    try:
        doc = json.loads((folder / RUN_MARKER).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT_NAME


def _run_writes(name: str) -> bool:
    # a hidden temporary an older slacbench left inside (".run.npz.tmp123.npz") counts as its file
    if name.startswith(".") and ".tmp" in name:
        name = name[1:].split(".tmp", 1)[0]
    return name in RUN_FILES


#: The output folder of ``slac run``: marked by a run record's ``run.json``.
RUN_FOLDER = FolderKind("run", f"slacbench {RUN_MARKER}", _is_run_folder, _run_writes)


def check_output_folder(out_dir: str | Path, inputs: Iterable[str | Path | None] = ()) -> Path:
    """``out_dir`` as an absolute path when a run may write it: it does not exist, is an
    empty folder, or is the folder of an earlier run (:data:`RUN_FOLDER`), and it is not one
    of ``inputs``, does not contain one and does not lie inside one (the run's source).
    Anything else raises :class:`OutputFolderError` and is left untouched."""
    out = check_folder(out_dir, RUN_FOLDER)
    check_apart(out_dir, inputs)
    return out


def _jsonable(value: Any) -> Any:
    """JSON-ready values with non-finite numbers as null."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _write_tum(path: Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    write_file(path, lambda tmp: write_tum(tmp, timestamps, poses))


def metrics_document(record: RunRecord) -> dict[str, Any]:
    """The content of ``metrics.json``."""
    return _jsonable({
        "source": record.source.label, "recording": record.scene.name, "seed": record.seed,
        "estimator": record.estimator, "config": dict(record.config),
        "metrics": dict(record.metrics), "wall_seconds": record.wall_seconds,
        "timings_s": dict(record.timings), "bound_applies": record.bound_applies,
        "bound_error": record.bound_error, "alignment": record.alignment,
        "versions": dict(record.versions),
    })


#: ``units`` of a 6-DOF ``cameras.json``.
UNITS_6DOF = ("camera poses [x, y, z, roll, pitch, yaw]: x, y, z in m (z above the floor), "
              "roll, pitch, yaw in rad (R = Rz(yaw) Ry(pitch) Rx(roll), positive pitch looks "
              "down); estimate_cov over that vector (m^2, m rad, rad^2); mount: the same pose "
              "in m and deg; lens in px (distortion k1 k2 p1 p2 k3 dimensionless); beacons x, y "
              "in m")
#: Keys of a camera's ``mount``, the scenario's camera mount keys (m, deg).
MOUNT_KEYS = ("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")


def mount_of(camera6: np.ndarray) -> dict[str, float]:
    """A 6-DOF camera ``(6,)`` (m, rad) as the scenario's mount keys (m, deg)."""
    values = [*camera6[:3], *np.degrees(camera6[3:6])]
    return {key: float(v) for key, v in zip(MOUNT_KEYS, values, strict=True)}


def sensors_document(record: RunRecord) -> dict[str, Any]:
    """The content of ``cameras.json``: planar cameras x, y in m, yaw in rad; 6-DOF cameras
    x, y, z in m, roll, pitch, yaw in rad, with their mounts in m and deg and their lenses
    (:data:`UNITS_6DOF`)."""
    scene, est = record.scene, record.estimate
    six_dof = scene.camera_dim == 6
    cams: list[dict[str, Any]] = []
    for k in range(scene.prior_cameras.shape[0]):
        entry: dict[str, Any] = {"index": k, "prior": scene.prior_cameras[k]}
        if est.cameras is not None:
            entry["estimate"] = est.cameras[-1, k]
        if est.cameras_cov is not None:
            entry["estimate_cov"] = est.cameras_cov[-1, k]
        if scene.truth_cameras is not None:
            entry["truth"] = scene.truth_cameras[k]
        if six_dof:
            for name in ("prior", "estimate", "truth"):
                if name in entry:
                    entry[f"{name}_mount"] = mount_of(np.asarray(entry[name], dtype=float))
            entry["lens"] = dataclasses.asdict(scene.lenses[k])
        else:
            entry["height_m"] = scene.camera_heights[k]
        cams.append(entry)
    beacons: list[dict[str, Any]] = []
    for j in range(scene.prior_beacons.shape[0]):
        b: dict[str, Any] = {"index": j, "prior": scene.prior_beacons[j]}
        if j < len(scene.beacon_ids):
            b["id"] = scene.beacon_ids[j]
        if est.beacons is not None:
            b["estimate"] = est.beacons[-1, j]
        if scene.truth_beacons is not None:
            b["truth"] = scene.truth_beacons[j]
        beacons.append(b)
    doc: dict[str, Any] = {"units": UNITS_6DOF if six_dof else "x, y in m; yaw in rad"}
    if six_dof:
        doc |= {"camera_model": "6dof", "point_height_m": scene.point_height}
    doc |= {"cameras": cams, "beacons": beacons}
    if est.range_calibration is not None:
        doc["range_calibration"] = est.range_calibration[-1]
    return _jsonable(doc)


def write_run_files(record: RunRecord, out_dir: str | Path, *, plot: bool = True,
                    recording: Recording | None = None,
                    inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write every output file of ``slac run`` into ``out_dir``, replacing an earlier run's
    folder whole (module docstring); return ``out_dir``. A folder that is not a run's, or that
    is, holds or lies inside one of ``inputs`` (the run's source), is refused before anything
    is written (:func:`check_output_folder`); a failed write (a full disk) raises an
    :class:`OSError` naming the file and leaves the earlier folder as it was.

    recording: the run's recording; with it the calibration exports of
    :func:`slacbench.eval.export.write_exports` (OpenCV YAML, ROS transforms and URDF, KITTI,
    a ROS 2 bag) are written too, or :data:`EXPORTS_SKIPPED` when the estimate cannot be
    exported."""
    with staged_folder(out_dir, RUN_FOLDER, inputs) as tmp:
        _write_files(record, tmp, plot)
        if recording is not None:
            _write_exports(record, recording, tmp)
    return Path(out_dir)


def _write_exports(record: RunRecord, recording: Recording, out: Path) -> None:
    from slacbench.eval.export import ExportError, write_exports

    try:
        write_exports(out, recording, record.estimate)
    except ExportError as exc:  # the estimate's own files stand; say why the exports do not
        write_text(out / EXPORTS_SKIPPED, f"{exc}\n")


def _save_record(record: RunRecord, out: Path) -> None:
    """``record.save(out)``, a failed write naming its file (the record writes ``run.npz``,
    then ``run.json``)."""
    try:
        record.save(out)
    except OSError as exc:
        if exc.filename is not None:
            raise
        failed = RECORD_FILE if (out / ARRAYS_FILE).exists() else ARRAYS_FILE
        raise OSError(exc.errno, exc.strerror or str(exc), str(out / failed)) from exc


def _write_files(record: RunRecord, out: Path, plot: bool) -> None:
    _save_record(record, out)
    write_text(out / "metrics.json", json.dumps(metrics_document(record), indent=2) + "\n")
    _write_tum(out / "estimate_tum.txt", record.estimate.timestamps, record.estimate.robot)
    if record.scene.truth_robot is not None:
        _write_tum(out / "groundtruth_tum.txt", record.scene.timestamps, record.scene.truth_robot)
    write_text(out / "cameras.json", json.dumps(sensors_document(record), indent=2) + "\n")
    if plot:
        from slacbench.eval.topview import plot_topview

        with naming(out / "run.png"):
            plot_topview(record.scene, {record.estimator: record.estimate}, out / "run.png")
