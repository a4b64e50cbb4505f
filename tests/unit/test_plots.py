"""The report's figures explain themselves: 0-based camera numbers as in the metric names,
legends beside the room or below the x labels (never over them), log timing axes that keep an
estimator with 0 ms updates, and the particle clouds' last update named as such."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.transforms import Bbox
from synthetic_runs import synthetic_record

from slacbench.estimators.base import Estimate
from slacbench.eval import plots
from slacbench.eval.run_record import Scene
from slacbench.eval.topview import topview_figure


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _legend_box(fig: Figure, legend: Legend) -> Bbox:
    """The legend's box in display pixels, after a full draw (so the layout has run)."""
    fig.canvas.draw()
    return legend.get_window_extent(fig.canvas.get_renderer())


def _texts(fig: Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_particle_clouds_number_cameras_from_0_with_the_legend_below_the_x_labels() -> None:
    record = synthetic_record(np.random.default_rng(0))
    fig = plots.particle_clouds_figure(record, title="clouds")
    assert fig is not None
    legend = fig.legends[0]
    labels = [t.get_text() for t in legend.get_texts()]
    assert "camera 0" in labels and "camera 1" in labels and "camera 2" not in labels
    box = _legend_box(fig, legend)
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent(renderer))
        assert not box.overlaps(ax.xaxis.label.get_window_extent(renderer))
        for tick in ax.get_xticklabels():
            assert not box.overlaps(tick.get_window_extent(renderer))


def test_particle_clouds_name_the_last_update_and_the_updates_never_reached() -> None:
    rng = np.random.default_rng(1)
    # a run of 30 updates asked for clouds at 0, 10 and 300 and kept its last one instead
    record = synthetic_record(rng, cloud_updates=(0, 10, 29), asked_updates=(0, 10, 300))
    fig = plots.particle_clouds_figure(record)
    assert fig is not None
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["update 0", "update 10", "update 29 (the last)"]
    assert "update 300 asked for, not reached" in fig._suptitle.get_text()
    # all asked-for updates reached: no such note
    reached = plots.particle_clouds_figure(synthetic_record(rng))
    assert reached is not None and reached._suptitle is None


def test_camera_convergence_labels_the_camera_by_its_metric_index() -> None:
    record = synthetic_record(np.random.default_rng(2))
    fig = plots.camera_convergence_figure(record, camera=1)
    assert fig is not None
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "camera 1 x error (m)", "camera 1 y error (m)", "camera 1 yaw error (deg)"]


def test_trajectories_legend_beside_the_map_and_cameras_numbered_from_0() -> None:
    record = synthetic_record(np.random.default_rng(3))
    fig = plots.trajectories_figure({"filter": record, "other": record})
    assert fig is not None
    (ax,) = fig.axes
    legend = ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [
        "ground truth", "filter", "other", "true cameras"]
    assert not _legend_box(fig, legend).overlaps(ax.get_window_extent(fig.canvas.get_renderer()))
    assert _texts(fig) == ["camera 0", "camera 1"]


def _beacon_scene_and_estimate() -> tuple[Scene, Estimate]:
    t = np.arange(20) * 0.5
    truth = np.stack([np.cos(t), np.sin(t), t], axis=1) * 10.0
    beacons = np.array([[-15.0, 0.0], [15.0, 5.0], [0.0, 20.0]])
    scene = Scene(name="beacons", timestamps=t, prior_cameras=np.zeros((0, 3)),
                  prior_camera_cov=np.zeros((0, 3, 3)), prior_beacons=beacons + 1.0,
                  camera_heights=np.zeros(0), camera_half_fov=np.zeros(0), truth_robot=truth,
                  truth_beacons=beacons)
    estimate = Estimate(timestamps=t, robot=truth + 0.2, update_seconds=np.full(20, 1e-4),
                        beacons=np.broadcast_to(beacons + 0.3, (20, 3, 2)).copy())
    return scene, estimate


def test_topview_lists_estimated_beacons_with_the_legend_off_the_room() -> None:
    scene, estimate = _beacon_scene_and_estimate()
    fig = topview_figure(scene, {"beacon-localization": estimate})
    (ax,) = fig.axes
    legend = ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["ground truth", "beacon-localization", "beacon-localization beacons",
                      "true beacons"]
    assert not _legend_box(fig, legend).overlaps(ax.get_window_extent(fig.canvas.get_renderer()))
    assert _texts(fig) == ["beacon 0", "beacon 1", "beacon 2"]


def test_topview_numbers_cameras_from_0() -> None:
    record = synthetic_record(np.random.default_rng(4))
    fig = topview_figure(record.scene, {"filter": record.estimate})
    assert _texts(fig) == ["camera 0", "camera 1"]
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "filter cameras" in labels and "hand-measured cameras" in labels


def _timing_table() -> pd.DataFrame:
    """ms per update of a filter (0.2-0.4 ms) and of a batch smoother (0 ms: all its work is in
    the final pass), at 1 and 2 cameras over 2 seeds."""
    rows = []
    for n in (1, 2):
        for seed in (0, 1):
            rows.append({"estimator": "filter", "n_cameras": float(n), "seed": seed,
                         "ms_per_update": 0.2 * n + 0.01 * seed, "robot_ate_m": 0.1})
            rows.append({"estimator": "smoother", "n_cameras": float(n), "seed": seed,
                         "ms_per_update": 0.0, "robot_ate_m": 0.05})
    return pd.DataFrame(rows)


def test_log_timing_lines_keep_an_estimator_with_0_ms_updates_at_a_named_floor() -> None:
    fig = plots.sweep_lines_figure(_timing_table(), "n_cameras", "estimator",
                                   [("robot_ate_m", "ATE (m)"), ("ms_per_update", "ms / update")],
                                   xlabel="cameras", logy=[False, True])
    assert fig is not None
    ate_ax, ms_ax = fig.axes
    assert ate_ax.get_yscale() == "linear" and ms_ax.get_yscale() == "log"
    floor = plots.log_floor(_timing_table()["ms_per_update"].to_numpy())
    assert floor == pytest.approx(0.01)
    at_floor = [line for line in ms_ax.get_lines() if line.get_marker() == plots.FLOOR_MARKER]
    assert at_floor and np.allclose(at_floor[0].get_ydata(), floor)
    assert ms_ax.get_ylim()[0] <= floor
    notes = [t.get_text() for t in ms_ax.get_legend().get_texts()]
    assert notes == ["value 0, drawn at 0.01"]
    # both series are in the figure's legend, the one at the floor included
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["filter", "smoother"]


def test_box_plots_of_timings_are_log_scale_with_0_ms_at_the_floor() -> None:
    df = _timing_table()
    fig = plots.box_plots_figure(df, [("robot_ate_m", "ATE (m)"), ("ms_per_update", "ms")],
                                 logy=["ms_per_update"])
    assert fig is not None
    ate_ax, ms_ax = fig.axes[:2]
    assert ate_ax.get_yscale() == "linear" and ms_ax.get_yscale() == "log"
    assert ms_ax.get_ylabel() == "ms (log)"
    assert [t.get_text() for t in ms_ax.get_legend().get_texts()] == ["value 0, drawn at 0.01"]
    # nothing positive to put on a log axis: the panel stays linear
    zeros = df.assign(ms_per_update=0.0)
    flat = plots.box_plots_figure(zeros, [("ms_per_update", "ms")], logy=["ms_per_update"])
    assert flat is not None and flat.axes[0].get_yscale() == "linear"


def _six_dof_record(estimator: str = "dead-reckoning"):
    from slacbench.datasets.sources import SourceSpec
    from slacbench.estimators import registry
    from slacbench.eval.pipeline import run_estimator

    spec = SourceSpec.parse("ceiling-4cam")
    rec = spec.load(0).window(0, 60)
    return run_estimator(registry.create(estimator), rec, 0, spec, with_bound=False)


def test_camera_view_draws_the_floor_through_the_lens_and_the_path_through_each_camera() -> None:
    record = _six_dof_record()
    fig = plots.camera_view_figure({"dead-reckoning": record}, camera=3)
    assert fig is not None
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert "robot path, true camera" in labels and "through dead-reckoning's camera" in labels
    lens = record.scene.lenses[3]
    # every drawn pixel lies inside the image: what the lens does not see is not drawn
    for line in ax.get_lines()[:-1]:
        uv = np.column_stack(line.get_data()).astype(float)
        uv = uv[np.isfinite(uv).all(axis=1)]
        assert np.all((uv >= -0.5) & (uv <= [lens.width + 0.5, lens.height + 0.5]))
    # the barrel distortion bends the straight floor lines: a grid line is not straight
    grid = [ln for ln in ax.get_lines() if ln.get_color() == "0.8"]
    bent = 0.0
    for line in grid:
        uv = np.column_stack(line.get_data()).astype(float)
        uv = uv[np.isfinite(uv).all(axis=1)]
        if len(uv) > 20:
            chord = uv[-1] - uv[0]
            normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
            bent = max(bent, float(np.abs((uv - uv[0]) @ normal).max()))
    assert bent > 5.0  # px off the chord


def test_camera_view_needs_6dof_cameras() -> None:
    record = synthetic_record(np.random.default_rng(0))
    assert plots.camera_view_figure({"x": record}, camera=0) is None
