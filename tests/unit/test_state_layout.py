"""The joint state's layout (:mod:`slacbench.core.layout`): every block, tiled once."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.errors import InputError
from slacbench.core.layout import StateLayout
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.ekf import EKFConfig, SLACKalmanFilter
from slacbench.estimators.sir import SIRConfig, SIRParticleFilter
from slacbench.eval import bound as bd


def _layouts() -> list[StateLayout]:
    out = []
    for n, m, d, scale, offsets in itertools.product((0, 1, 3), (0, 1, 3), (3, 6),
                                                     (False, True), (False, True)):
        for g in sorted({0, 1, m}):
            if g > m:
                continue
            splits: list[tuple[tuple[int, ...], tuple[int, ...]]] = [((), ())]
            if n:
                splits.append(((n - 1,), (5,)))
            if n > 1:
                splits.append(((1, 0), (7, 2)))
            for cams, frames in splits:
                out.append(StateLayout(n, m, g, d, scale, offsets, cams, frames))
    return out


@pytest.mark.parametrize("layout", _layouts(), ids=repr)
def test_blocks_tile_the_state_without_gaps_or_overlaps(layout: StateLayout) -> None:
    covered = [i for sl in layout.blocks() for i in range(sl.start, sl.stop)]
    assert covered == list(range(layout.dim))
    n, m, g, d = (layout.n_cameras, layout.n_beacons, layout.range_calibration_groups,
                  layout.camera_dim)
    b = len(layout.split_cameras)
    assert layout.dim == (3 + d * n + 2 * m + 2 * g + 2 * layout.wheel_scale
                          + n * layout.clock_offsets + d * b)
    # The named spans are consecutive, in the documented order.
    spans = [layout.robot, layout.cameras, layout.beacons, layout.range_calibrations,
             layout.calibration_states, layout.splits]
    assert spans[0].start == 0 and spans[-1].stop == layout.dim
    assert all(a.stop == c.start for a, c in itertools.pairwise(spans))
    assert layout.slac_dim == layout.range_calibrations.stop
    assert layout.static == slice(3, layout.dim)
    assert layout.in_static(layout.cameras) == slice(0, d * n)


@pytest.mark.parametrize("layout", _layouts(), ids=repr)
def test_calibration_states_and_segments_leave_the_joint_state_in_place(
        layout: StateLayout) -> None:
    plain = StateLayout(layout.n_cameras, layout.n_beacons, layout.range_calibration_groups,
                        layout.camera_dim)
    assert plain.dim == plain.slac_dim == layout.slac_dim
    assert layout.blocks()[:len(plain.blocks())] == plain.blocks()
    assert layout.angle_indices[:len(plain.angle_indices)] == plain.angle_indices
    if layout.scale_slice is not None:
        assert layout.scale_slice == slice(layout.slac_dim, layout.slac_dim + 2)
    if layout.offset_slice is not None:
        assert layout.offset_slice.stop - layout.offset_slice.start == layout.n_cameras
        assert [layout.clock_offset(k) for k in range(layout.n_cameras)] == list(
            range(layout.offset_slice.start, layout.offset_slice.stop))


def test_planar_and_6dof_indices() -> None:
    planar = StateLayout(n_cameras=2, n_beacons=3, range_calibration_groups=1)
    assert (planar.dim, planar.camera(1), planar.beacon(0), planar.range_calibration(2)) == (
        17, slice(6, 9), slice(9, 11), slice(15, 17))
    assert planar.angle_indices == (2, 5, 8)
    six = StateLayout(n_cameras=2, n_beacons=2, range_calibration_groups=2, camera_dim=6,
                      wheel_scale=True, clock_offsets=True)
    assert six.camera(1) == slice(9, 15) and six.beacons == slice(15, 19)
    assert six.range_calibration(1) == six.range_calibration_group(1) == slice(21, 23)
    assert six.scale_slice == slice(23, 25) and six.offset_slice == slice(25, 27)
    assert six.angle_indices == (2, 6, 7, 8, 12, 13, 14)
    assert models.StateLayout is StateLayout


def test_bump_segments() -> None:
    lay = StateLayout(n_cameras=3, camera_dim=3, clock_offsets=True, split_cameras=(2, 0),
                      split_frames=(10, 4))
    assert lay.splits == slice(15, 21)
    assert lay.camera_before(2) == slice(15, 18) and lay.camera_before(0) == slice(18, 21)
    assert lay.camera_segment(2, 9) == lay.camera_before(2)
    assert lay.camera_segment(2, 10) == lay.camera(2) == slice(9, 12)
    assert lay.camera_segment(1, 0) == lay.camera(1)
    assert lay.angle_indices == (2, 5, 8, 11, 17, 20)
    with pytest.raises(IndexError, match="no bump segment"):
        lay.camera_before(1)
    assert lay.with_calibration() == StateLayout(3, split_cameras=(2, 0), split_frames=(10, 4))


def test_clock_offsets_without_cameras_are_an_empty_block() -> None:
    lay = StateLayout(n_beacons=1, clock_offsets=True)
    assert lay.offset_slice == slice(5, 5) and lay.dim == 5
    assert StateLayout().offset_slice is None and StateLayout().scale_slice is None
    with pytest.raises(IndexError, match="no clock offsets"):
        StateLayout(n_cameras=1).clock_offset(0)


def test_out_of_range_blocks_are_refused() -> None:
    lay = StateLayout(n_cameras=1, n_beacons=1)
    for call in (lambda: lay.camera(1), lambda: lay.beacon(-1), lambda: lay.range_calibration(0),
                 lambda: lay.range_calibration_group(0)):
        with pytest.raises(IndexError):
            call()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n_cameras": -1}, "sensor counts must be non-negative"),
    ({"n_beacons": 1.5}, "n_beacons must be an integer"),
    ({"n_cameras": True}, "n_cameras must be an integer"),
    ({"n_beacons": 3, "range_calibration_groups": 2}, "range_calibration_groups must be 0, 1"),
    ({"camera_dim": 4}, "camera_dim must be 3"),
    ({"camera_dim": True}, "camera_dim must be 3"),
    ({"wheel_scale": 1}, "wheel_scale must be true or false"),
    ({"n_cameras": 2, "split_cameras": (2,), "split_frames": (5,)}, "split cameras"),
    ({"n_cameras": 2, "split_cameras": (1,), "split_frames": (0,)}, "split cameras"),
    ({"n_cameras": 2, "split_cameras": (1, 1), "split_frames": (3, 4)}, "split cameras"),
    ({"n_cameras": 2, "split_cameras": (1,), "split_frames": ()}, "split cameras"),
])
def test_bad_layouts_are_refused_in_one_line(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(InputError, match=message) as err:
        StateLayout(**kwargs)  # type: ignore[arg-type]
    assert "\n" not in str(err.value)


# -- every estimator and the bound take their blocks from it ----------------------------------


@pytest.fixture(scope="module")
def bumped() -> Recording:
    edits = (("bump.camera", 1), ("bump.time_s", 2.0), ("bump.translation_m", 0.1),
             ("clocks.offset_s", 0.1))
    return SourceSpec("tiny-2cam", scenario_set=edits).load(0).window(0, 30)


def test_the_ekf_and_the_sir_state_is_the_recordings_layout_with_its_calibration_states(
        bumped: Recording) -> None:
    want = bumped.layout.with_calibration(wheel_scale=True, clock_offsets=True)
    kf = SLACKalmanFilter(bumped, EKFConfig(calibrate_odometry=True, estimate_time_offset=True))
    assert kf.layout == want and kf.dim == want.dim == bumped.layout.dim + 2 + 2
    assert (kf.scale_slice, kf.offset_slice) == (want.scale_slice, want.offset_slice)
    sir = SIRParticleFilter(SIRConfig(particles_min=50, particles_max=50,
                                      calibrate_odometry=True, estimate_time_offset=True))
    assert sir.state_layout(bumped) == want
    state = sir.initialize(bumped, np.random.default_rng(0))
    assert state.layout == want and state.particles.shape == (50, want.dim)


def test_the_bound_splits_a_bumped_camera_into_a_segment_of_the_layout(
        bumped: Recording) -> None:
    states = bd.BoundStates(odometry_scale=True, time_offsets=True)
    lay = bd._bound_layout(bumped, states)
    assert lay.split_cameras == (1,) and lay.split_frames[0] >= 1
    assert lay == replace(bumped.layout.with_calibration(True, True), split_cameras=(1,),
                          split_frames=lay.split_frames)
    model = bd._linearize(bd.centred_recording(bumped)[0], states)
    s = lay.dim - 3
    assert model.static_prior_cov.shape == (s, s)
    before = lay.in_static(lay.camera_before(1))
    np.testing.assert_array_equal(model.static_prior_cov[before, before],
                                  bumped.prior.camera_cov[1])
