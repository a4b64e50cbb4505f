"""Physically impossible input is refused at every boundary, with one line naming the field.

The cases users reported (a detection a kilometre outside the image, a negative laser range
limit, camera heights pushed below the floor, cameras and furniture outside the room,
duplicated or reordered detection rows, a recording.json that is not an object), the rules
around them, and the inputs that must keep loading: the built-in scenarios, the shipped
conformance recordings and the simulator's own output near the image border.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from assertions import one_line  # noqa: E402  (tests/unit is on the path)

from slacbench.core.errors import InputError
from slacbench.core.recording import (
    IMAGE_MARGIN_PX,
    Recording,
    RecordingError,
    load_recording,
    save_recording,
)
from slacbench.datasets.detector import DetectionError
from slacbench.datasets.footage import read_detections_csv, read_odometry_csv, recording_from_files
from slacbench.datasets.laser import LaserConfigError
from slacbench.datasets.scenario import (
    SCENARIO_DIR,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    scenario_from_dict,
)
from slacbench.datasets.simulator import simulate
from slacbench.eval.cli import main


@pytest.fixture(scope="module")
def rec() -> Recording:
    data = tomllib.loads((SCENARIO_DIR / "tiny-2cam.toml").read_text())
    data["robot"]["duration"] = 6.0
    data["beacons"] = {"positions": [[1.0, 1.0], [5.0, 4.0]]}
    data["laser"] = {"n_beams": 9}
    return simulate(scenario_from_dict(data), 0)


def _saved(rec: Recording, directory: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    save_recording(rec, directory)
    with np.load(directory / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    return json.loads((directory / "recording.json").read_text()), arrays


def _write(directory: Path, meta: Any, arrays: dict[str, np.ndarray]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "recording.json").write_text(json.dumps(meta))
    np.savez_compressed(directory / "arrays.npz", **arrays)  # type: ignore[arg-type]
    return directory


# -- recordings ---------------------------------------------------------------------------------

def test_a_detection_far_outside_the_image_is_refused(rec, tmp_path) -> None:
    meta, arrays = _saved(rec, tmp_path / "ok")
    det = np.array(arrays["cameras.detections"])
    k = int(np.flatnonzero(arrays["cameras.detected"][:, 0])[0])
    det[k, 0] = [1e6, 1e6]
    arrays["cameras.detections"] = det
    with pytest.raises(RecordingError) as exc:
        load_recording(_write(tmp_path / "bad", meta, arrays))
    one_line(exc, "detections", "camera 0", f"frame {k}", "1e+06", "640x480")


def test_detections_within_half_a_pixel_of_the_border_are_kept(rec) -> None:
    det = np.array(rec.cameras.detections)
    k = int(np.flatnonzero(rec.cameras.detected[:, 1])[0])
    det[k, 1] = [-IMAGE_MARGIN_PX, 480 + IMAGE_MARGIN_PX]
    kept = replace(rec.cameras, detections=det)
    assert kept.detections[k, 1, 0] == -IMAGE_MARGIN_PX
    det[k, 1] = [640.6, 240.0]
    with pytest.raises(RecordingError) as exc:
        replace(rec.cameras, detections=det)
    one_line(exc, "camera 1", "640.6")
    # A pixel not marked detected is not a measurement: it is dropped, whatever it holds.
    det[k, 1] = [1e6, 1e6]
    seen = np.array(rec.cameras.detected)
    seen[k, 1] = False
    assert np.isnan(replace(rec.cameras, detections=det, detected=seen).detections[k, 1]).all()


def test_the_simulator_marks_only_detections_inside_the_image() -> None:
    # paper-3cam drives past the image borders; every detection it keeps lies inside.
    scenario = load_scenario("paper-3cam")
    sim = simulate(replace(scenario, robot=replace(scenario.robot, duration=30.0)), 5)
    px = sim.cameras.detections[sim.cameras.detected]
    assert px[:, 0].min() >= 0 and px[:, 0].max() < 640
    assert px[:, 1].min() >= 0 and px[:, 1].max() < 480


def test_a_negative_laser_range_limit_is_refused(rec, tmp_path) -> None:
    meta, arrays = _saved(rec, tmp_path / "ok")
    meta["laser"]["max_range"] = -8
    with pytest.raises(RecordingError) as exc:
        load_recording(_write(tmp_path / "bad", meta, arrays))
    one_line(exc, "laser max_range", "-8")
    data = tomllib.loads((SCENARIO_DIR / "tiny-2cam.toml").read_text())
    data["laser"] = {"max_range": -8.0}
    with pytest.raises(LaserConfigError) as exc2:
        scenario_from_dict(data)
    one_line(exc2, "max_range", "-8")


@pytest.mark.parametrize("change, words", [
    (lambda r: replace(r.cameras, heights=np.array([1.0, -0.2])), ("camera heights", "camera 1",
                                                                   "-0.2")),
    (lambda r: replace(r.cameras, heights=np.array([0.0, 1.0])), ("camera heights", "camera 0")),
    (lambda r: replace(r.cameras, pixel_cov=np.array([np.eye(2), [[1.0, 2.0], [2.0, 1.0]]])),
     ("pixel covariance 1", "positive definite")),
    (lambda r: replace(r.prior, camera_cov=-np.array(r.prior.camera_cov)),
     ("prior camera covariance 0", "positive definite")),
    (lambda r: replace(r.ranges, value=np.array(r.ranges.value) - 50.0),
     ("range values", "negative")),
    (lambda r: replace(r.ranges, sigma=-0.1), ("range sigma", "-0.1")),
    (lambda r: replace(r.ranges, antenna=np.zeros(3)), ("range antenna",)),
    (lambda r: replace(r.ranges, beacon_ids=("B0", "B0")), ("beacon_ids", "distinct")),
    (lambda r: replace(r.laser, max_range=-8.0), ("laser max_range", "-8")),
    (lambda r: replace(r.laser, ranges=np.array(r.laser.ranges) - 100.0),
     ("laser ranges", "frame 0 beam 0")),
    (lambda r: replace(r.laser, ranges=np.array(r.laser.ranges) + 100.0), ("laser ranges",)),
    (lambda r: replace(r, ground_truth=replace(r.ground_truth, range_calibration=np.ones((2, 2)))),
     ("ground-truth range_calibration",)),
])
def test_impossible_recording_values_are_refused(rec, change, words) -> None:
    with pytest.raises(RecordingError) as exc:
        change(rec)
    one_line(exc, *words)


def test_a_small_negative_range_within_its_noise_is_kept(rec) -> None:
    value = np.array(rec.ranges.value)
    value[0] = -2.0 * rec.ranges.sigma
    assert replace(rec.ranges, value=value).value[0] < 0


@pytest.mark.parametrize("meta_text, words", [
    ("[1, 2, 3]", ("recording.json", "JSON object", "list")),
    ('"a string"', ("JSON object", "str")),
    ("{not json", ("cannot read",)),
])
def test_recording_json_that_is_not_an_object(rec, tmp_path, meta_text, words) -> None:
    save_recording(rec, tmp_path)
    (tmp_path / "recording.json").write_text(meta_text)
    with pytest.raises(RecordingError) as exc:
        load_recording(tmp_path)
    one_line(exc, *words)


@pytest.mark.parametrize("edit, words", [
    (lambda m: m.pop("name"), ("lacks", "'name'")),
    (lambda m: m["odometry_noise"].pop("trans_floor"), ("odometry_noise.", "trans_floor")),
    (lambda m: m["odometry_noise"].update(trans_floor="0.1"), ("trans_floor", "number", "'0.1'")),
    (lambda m: m["odometry_noise"].update(alphas=[1, 2]), ("alphas", "four numbers")),
    (lambda m: m.update(cameras={"f": 1}), ("cameras", "list")),
    (lambda m: m["cameras"][0].update(width=640.5), ("cameras[0].", "width", "integer")),
    (lambda m: m["cameras"][0].update(zoom=2), ("unknown key", "zoom")),
    (lambda m: m["ranges"].update(sigma=True), ("ranges.", "sigma", "number")),
    (lambda m: m["ranges"].update(calibration_groups=1e400), ("calibration_groups", "integer")),
    (lambda m: m["ranges"].update(beacon_ids="B0"), ("beacon_ids", "list of strings")),
    (lambda m: m.update(metadata=["source"]), ("metadata", "object of strings")),
    (lambda m: m.update(laser=[8.0]), ("'laser'", "object", "list")),
    (lambda m: m["occupancy"].update(origin="0,0"), ("occupancy.origin",)),
    (lambda m: m["cameras"][0].update(f=-400.0), ("focal length",)),
])
def test_recording_json_with_wrong_types_or_missing_keys(rec, tmp_path, edit, words) -> None:
    meta, arrays = _saved(rec, tmp_path / "ok")
    edit(meta)
    with pytest.raises(RecordingError) as exc:
        load_recording(_write(tmp_path / "bad", meta, arrays))
    one_line(exc, *words)


@pytest.mark.parametrize("edit, words", [
    (lambda a: a.pop("timestamps"), ("arrays.npz lacks", "'timestamps'")),
    (lambda a: a.pop("cameras.detected"), ("lacks", "'cameras.detected'")),
    (lambda a: a.update({"cameras.detected": a["cameras.detected"].astype(float)}),
     ("'cameras.detected'", "boolean", "float64")),
    (lambda a: a.update({"ranges.frame": a["ranges.frame"].astype(float)}),
     ("'ranges.frame'", "integer")),
    (lambda a: a.update({"odometry": a["odometry"].astype(complex)}),
     ("'odometry'", "real numbers", "complex")),
    (lambda a: a.update({"timestamps": a["timestamps"].astype(str)}), ("'timestamps'", "real")),
    (lambda a: a.update({"occupancy.cells": a["occupancy.cells"].astype(bool)}),
     ("'occupancy.cells'", "integer")),
    (lambda a: a.update({"cameras.heights": a["cameras.heights"][:1]}), ("camera heights",
                                                                         "shape")),
])
def test_arrays_missing_or_of_the_wrong_dtype(rec, tmp_path, edit, words) -> None:
    meta, arrays = _saved(rec, tmp_path / "ok")
    edit(arrays)
    with pytest.raises(RecordingError) as exc:
        load_recording(_write(tmp_path / "bad", meta, arrays))
    one_line(exc, *words)


def test_truncated_or_foreign_arrays_file(rec, tmp_path) -> None:
    save_recording(rec, tmp_path)
    whole = (tmp_path / "arrays.npz").read_bytes()
    for cut in (10, len(whole) // 2, len(whole) - 30):
        (tmp_path / "arrays.npz").write_bytes(whole[:cut])
        with pytest.raises(RecordingError) as exc:
            load_recording(tmp_path)
        one_line(exc, "cannot read recording")
    np.save(tmp_path / "plain.npy", np.zeros(3))
    (tmp_path / "arrays.npz").write_bytes((tmp_path / "plain.npy").read_bytes())
    with pytest.raises(RecordingError) as exc:
        load_recording(tmp_path)
    one_line(exc, "not an npz archive")


# -- scenario files -----------------------------------------------------------------------------

def _tiny(**sections: dict[str, Any]) -> dict[str, Any]:
    data = tomllib.loads((SCENARIO_DIR / "tiny-2cam.toml").read_text())
    for key, table in sections.items():
        data.setdefault(key, {}).update(table)
    return data


@pytest.mark.parametrize("sections, error, words", [
    ({"cameras": {"mounts": [{"x": 0.0, "y": 2.5, "yaw_deg": 0.0},
                             {"x": 9.0, "y": 1.0, "yaw_deg": 160.0}]}},
     ScenarioError, ("[cameras] mounts[1]", "(9, 1)", "outside", "6 x 5 m room")),
    ({"cameras": {"mounts": [{"x": 0.0, "y": -0.5, "yaw_deg": 0.0}]}},
     ScenarioError, ("mounts[0]", "outside")),
    ({"cameras": {"mounts": [{"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "mount_height": 3.0}]}},
     ScenarioError, ("mount_height 3", "above the walls")),
    ({"cameras": {"mounts": [{"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "mount_height": 0.2}]}},
     ScenarioError, ("mount_height 0.2", "detected_point_height 0.25")),
    ({"room": {"furniture": [{"x0": 5.5, "y0": 1.0, "x1": 6.5, "y1": 2.0}]}},
     ScenarioError, ("[room] furniture[0]", "5.5..6.5", "outside")),
    ({"room": {"furniture": [{"x0": 1.0, "y0": 1.0, "x1": 2.0, "y1": 2.0, "height": 4.0}]}},
     ScenarioError, ("furniture[0] height 4", "above the walls")),
    ({"beacons": {"positions": [[1.0, 1.0], [30.0, 1.0]], "calibration_groups": 0}},
     ScenarioError, ("[beacons] positions[1]", "(30, 1)", "outside")),
    ({"beacons": {"positions": [[1.0, 1.0], [1.0, 1.0]]}}, ScenarioError, ("share one position",)),
    ({"beacons": {"positions": [[1.0, 1.0, 2.0]]}}, ScenarioError, ("[x, y]",)),
    ({"beacons": {"positions": [[1.0, 1.0]], "offset": math.nan}}, ScenarioError, ("offset",)),
    ({"robot": {"detected_point_height": -0.1}}, ScenarioError, ("detected_point_height -0.1",)),
    ({"robot": {"path": "custom", "waypoints": [[1.0, 1.0], [7.0, 1.0]]}},
     ScenarioError, ("[robot] waypoints[1]", "outside")),
    ({"cameras": {"width": 640.5}}, ScenarioError, ("[cameras] width", "integer")),
    ({"cameras": {"cx": "320"}}, ScenarioError, ("[cameras] cx", "number")),
    ({"room": {"furniture": [{"x0": "a", "y0": 0.0, "x1": "b", "y1": 1.0}]}},
     ScenarioError, ("furniture", "x0", "number")),
    ({"laser": {"n_beams": 1}}, LaserConfigError, ("n_beams",)),
    ({"laser": {"max_range": 0.0}}, LaserConfigError, ("max_range",)),
])
def test_impossible_scenarios_are_refused(sections, error, words) -> None:
    with pytest.raises(error) as exc:
        scenario_from_dict(_tiny(**sections), "fuzz")
    one_line(exc, *words)


def test_cameras_on_the_walls_and_built_ins_are_accepted() -> None:
    for name in builtin_scenarios():
        load_scenario(name)
    on_walls = _tiny(cameras={"mounts": [{"x": 0.0, "y": 0.0, "yaw_deg": 45.0},
                                         {"x": 6.0, "y": 5.0, "yaw_deg": -135.0}]})
    assert len(scenario_from_dict(on_walls, "walls").cameras.mounts) == 2


def test_shipped_conformance_recordings_load() -> None:
    root = resources.files("slacbench.estimators") / "conformance"
    names = [p.name for p in root.iterdir() if p.is_dir()]
    assert names
    for name in names:
        with resources.as_file(root / name) as d:
            assert load_recording(d).n_frames >= 2


# -- detections CSV and slac detect -------------------------------------------------------------

HEADER = "camera,frame,time_s,detected,u_px,v_px,area_px"


def _detections(rows: list[tuple[int, int, float, str]]) -> str:
    return HEADER + "\n" + "\n".join(
        f"{c},{f},{t:.3f},1,{uv},{a}" if uv else f"{c},{f},{t:.3f},0,,,0"
        for c, f, t, uv, a in ((c, f, t, uv, 40) for c, f, t, uv in rows)) + "\n"


def _synchronous(n_frames: int = 10) -> list[tuple[int, int, float, str]]:
    return [(k, f, 0.2 * f, "320.0,300.0" if f % 2 else "") for k in (0, 1)
            for f in range(n_frames)]


def test_duplicated_detection_rows_are_refused(tmp_path) -> None:
    rows = _synchronous()
    rows.insert(3, rows[3])
    (tmp_path / "d.csv").write_text(_detections(rows))
    with pytest.raises(DetectionError) as exc:
        read_detections_csv(tmp_path / "d.csv")
    one_line(exc, "d.csv", "camera 0", "frame 3", "twice")


def test_one_cameras_times_out_of_order_are_refused(tmp_path) -> None:
    rows = _synchronous()
    c, f, _, uv = rows[14]
    rows[14] = (c, f, 0.2 * 3 - 0.05, uv)  # camera 1 frame 4 before its frame 3
    (tmp_path / "d.csv").write_text(_detections(rows))
    with pytest.raises(DetectionError) as exc:
        read_detections_csv(tmp_path / "d.csv")
    one_line(exc, "camera 1", "times must increase", "frame 4")


def test_detected_rows_outside_the_rigs_image_are_refused(tmp_path) -> None:
    rows = _synchronous()
    rows[5] = (0, 5, 1.0, "1000000.0,1000000.0")
    (tmp_path / "d.csv").write_text(_detections(rows))
    table = read_detections_csv(tmp_path / "d.csv")
    times = np.array([-1.0, 5.0])
    poses = np.array([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0]])
    with pytest.raises(InputError) as exc:
        recording_from_files(table, times, poses, load_scenario("tiny-2cam"))
    one_line(exc, "camera 0", "frame 5", "outside", "640x480")


def test_a_frame_index_far_past_the_others_is_refused_before_allocating(tmp_path) -> None:
    rows = _synchronous(3) + [(0, 10**12, 0.8, "")]
    (tmp_path / "d.csv").write_text(_detections(rows))
    table = read_detections_csv(tmp_path / "d.csv")
    with pytest.raises(DetectionError) as exc:
        recording_from_files(table, np.array([-1.0, 5.0]), np.zeros((2, 3)),
                             load_scenario("tiny-2cam"))
    one_line(exc, "numbered 0..T-1", "frame 3 is missing")


def test_height_offset_below_the_detected_point_is_refused(tmp_path, capsys) -> None:
    (tmp_path / "d.csv").write_text(_detections(_synchronous()))
    (tmp_path / "odo.csv").write_text("time_s,x_m,y_m,yaw_rad\n-1.0,1.0,1.0,0.0\n5.0,2.0,1.0,0.0\n")
    times, poses = read_odometry_csv(tmp_path / "odo.csv")
    assert times.size == 2 and poses.shape == (2, 3)
    args = ["detect", "--from-csv", str(tmp_path / "d.csv"), "--odometry", str(tmp_path / "odo.csv"),
            "--rig", "tiny-2cam", "--recording", str(tmp_path / "rec")]
    assert main([*args, "--height-offset", "0.02"]) == 0
    capsys.readouterr()
    assert main([*args, "--height-offset", "-5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    assert "camera heights" in err and "must be positive" in err and "-4.05" in err


def test_an_ascii_pgm_pixel_past_16_bits_is_refused_not_wrapped(tmp_path) -> None:
    from slacbench.core.occupancy import MapError, read_pgm

    (tmp_path / "m.pgm").write_bytes(b"P2\n2 1\n65535\n0 65536\n")  # 65536 would wrap to 0
    with pytest.raises(MapError) as exc:
        read_pgm(tmp_path / "m.pgm")
    one_line(exc, "pixel value 65536", "0..65535")
