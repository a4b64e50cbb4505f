"""What a run reads: a :class:`SourceSpec` names a recording source and how to change it.

The source is one of: a built-in scenario name (``paper-3cam``) or a scenario TOML path, which is
simulated with the run's seed; a directory written by ``slac simulate`` (or
:func:`slacbench.core.recording.save_recording`); or a real data set named in
:data:`REAL_DATASETS`. The spec adds, for scenarios, the first ``n_cameras`` camera mounts and
``section.field`` edits; detections ``ideal`` (the simulator's projections) or ``images``
(rendered camera frames through the MOG2 front end); and for any source a frame window.
:meth:`SourceSpec.load` gives the :class:`Recording`. On the command line a source is a string
(:meth:`SourceSpec.parse`): the name, with the suffix ``+images`` for image detections
(``paper-3cam+images``).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slacbench.core.errors import InputError
from slacbench.core.recording import Recording, RecordingError, load_recording
from slacbench.datasets.scenario import (
    Scenario,
    ScenarioError,
    builtin_scenarios,
    check_drive,
    load_scenario,
)
from slacbench.datasets.simulator import simulate

#: Suffix of a scenario source whose detections come from rendered images.
IMAGES_SUFFIX = "+images"

#: Where camera detections come from: the simulator's ideal ones, or rendered images.
DETECTION_KINDS = ("ideal", "images")
#: Scenario sections a spec's ``section.field`` edits may change.
EDITABLE_SECTIONS = ("room", "robot", "odometry", "cameras", "prior", "people", "bump", "clocks",
                     "wheels", "kidnap")

#: Real recordings shipped inside installed packages: name -> "module:function" returning a
#: Recording. Nothing is downloaded.
REAL_DATASETS: dict[str, str] = {
    "plaza1": "slacbench.datasets.plaza:load_plaza1",
    "plaza2": "slacbench.datasets.plaza:load_plaza2",
    # the published protocols that give the estimators the beacon survey
    "plaza1-surveyed": "slacbench.datasets.plaza:load_plaza1_surveyed",
    "plaza2-surveyed": "slacbench.datasets.plaza:load_plaza2_surveyed",
}


class SourceError(InputError):
    """A source name or path resolves to nothing usable."""


def _real_loader(name: str) -> Callable[[], Recording]:
    module_name, func_name = REAL_DATASETS[name].split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise SourceError(f"real data set {name!r} is not available: {exc}") from None
    loader: Callable[[], Recording] = getattr(module, func_name)
    return loader


def source_names() -> list[str]:
    """Built-in scenarios and real data sets, for ``slac list``."""
    return builtin_scenarios() + sorted(REAL_DATASETS)


def _is_recording_dir(name: str) -> bool:
    # any directory is meant as a recording; load_recording says what one lacks
    return Path(name).is_dir()


@dataclass(frozen=True)
class SourceSpec:
    """One recording source and the changes a run makes to it.

    source: a built-in scenario name, a scenario TOML path, a recording directory or a real
    data set name. label: how tables and figures name it (derived when empty). n_cameras:
    keep only the scenario's first n camera mounts. scenario_set: sorted ``(section.field,
    value)`` edits of a simulated scenario (e.g. ``("robot.duration", 40.0)``). detections:
    ``ideal`` or ``images`` (scenarios only). window ``(start, stop)``: keep frames
    start..stop-1 (:meth:`Recording.window`), e.g. to shorten a real recording.
    """

    source: str
    label: str = ""
    n_cameras: int | None = None
    scenario_set: tuple[tuple[str, Any], ...] = ()
    detections: str = "ideal"
    window: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if not self.source:
            raise SourceError("a source needs a name")
        if self.window is not None:
            if len(self.window) != 2 or not all(isinstance(w, int) and not isinstance(w, bool)
                                                for w in self.window) \
                    or not 0 <= self.window[0] < self.window[1]:
                raise SourceError(f"window must be [start, stop] with 0 <= start < stop, "
                                  f"got {list(self.window)}")
            object.__setattr__(self, "window", (int(self.window[0]), int(self.window[1])))
        if self.n_cameras is not None and (not isinstance(self.n_cameras, int)
                                           or isinstance(self.n_cameras, bool)
                                           or self.n_cameras < 0):
            raise SourceError(f"n_cameras must be an integer >= 0, got {self.n_cameras!r}")
        if self.detections not in DETECTION_KINDS:
            raise SourceError(f"detections must be one of {', '.join(DETECTION_KINDS)}, "
                              f"not {self.detections!r}")
        object.__setattr__(self, "scenario_set", tuple(sorted(
            (str(k), v) for k, v in self.scenario_set)))
        for key, _ in self.scenario_set:
            if key.count(".") != 1:
                raise SourceError(f"scenario override {key!r} must be 'section.field'")
        if not self.label:
            label = self.source
            if self.n_cameras is not None:
                label += f"[{self.n_cameras}cam]"
            if self.scenario_set:
                label += "[" + ",".join(f"{k}={v}" for k, v in self.scenario_set) + "]"
            if self.detections != "ideal":
                label += f"[{self.detections}]"
            if self.window is not None:
                label += f"[{self.window[0]}:{self.window[1]}]"
            object.__setattr__(self, "label", label)

    @classmethod
    def parse(cls, text: str) -> SourceSpec:
        """The spec a command-line string names: ``NAME`` or ``SCENARIO+images``."""
        text = text.strip()
        if text.endswith(IMAGES_SUFFIX) and not (text in REAL_DATASETS or _is_recording_dir(text)):
            return cls(text[: -len(IMAGES_SUFFIX)], label=text, detections="images")
        return cls(text, label=text)

    @property
    def simulated(self) -> bool:
        """True when the source is simulated (so the seed changes the data)."""
        return not (self.source in REAL_DATASETS or _is_recording_dir(self.source)
                    or _is_bag(self.source))

    @property
    def edits_scenario(self) -> bool:
        """True when the spec changes the scenario (camera count, edits or image detections)."""
        return self.n_cameras is not None or bool(self.scenario_set) or \
            self.detections != "ideal"

    def whole(self) -> SourceSpec:
        """The same source without the frame window (its label derived anew)."""
        return dataclasses.replace(self, label="", window=None)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (keys source, label, n_cameras, set, detections, window)."""
        return {"source": self.source, "label": self.label, "n_cameras": self.n_cameras,
                "set": dict(self.scenario_set), "detections": self.detections,
                "window": None if self.window is None else list(self.window)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SourceSpec:
        """The spec :meth:`to_dict` wrote; other keys of ``d`` are ignored."""
        try:
            window = d.get("window")
            return cls(str(d["source"]), str(d.get("label", "")), d.get("n_cameras"),
                       tuple(dict(d.get("set") or {}).items()),
                       str(d.get("detections", "ideal")),
                       None if window is None else tuple(window))
        except (KeyError, TypeError, ValueError) as exc:
            raise SourceError(f"malformed source spec {dict(d)!r}: {exc!r}") from None

    def scenario(self) -> Scenario:
        """The scenario with this spec's camera count and edits applied."""
        if not self.simulated:
            raise SourceError(f"source {self.source!r} is not a scenario; n_cameras, set and "
                              "detections apply to simulated scenarios only")
        try:
            scenario = load_scenario(self.source)
        except ScenarioError as exc:
            path = Path(self.source)
            if path.suffix or path.exists():
                raise
            raise SourceError(
                f"unknown source {self.source!r}: not a scenario, recording directory or data "
                f"set; known: {', '.join(source_names())}") from exc
        if self.n_cameras is not None:
            mounts = scenario.cameras.mounts
            if self.n_cameras > len(mounts):
                raise SourceError(f"{self.source} has {len(mounts)} cameras, not {self.n_cameras}")
            scenario = dataclasses.replace(scenario, cameras=dataclasses.replace(
                scenario.cameras, mounts=mounts[:self.n_cameras]))
        for dotted, value in self.scenario_set:
            section, name = dotted.split(".")
            if section not in EDITABLE_SECTIONS:
                raise SourceError(f"scenario override {dotted!r}: unknown section {section!r}; "
                                  f"editable: {', '.join(EDITABLE_SECTIONS)}")
            sub = getattr(scenario, section)
            if name not in {f.name for f in dataclasses.fields(sub)}:
                raise SourceError(f"scenario override {dotted!r}: [{section}] has no {name!r}")
            try:
                scenario = dataclasses.replace(scenario, **{section: dataclasses.replace(
                    sub, **{name: value})})
            except (TypeError, ScenarioError) as exc:
                raise SourceError(f"scenario override {dotted}={value!r}: {exc}") from None
        if self.scenario_set:
            # an edit of speed, turn rate or path can take the robot through a wall: refused
            # here, when a plan is checked, not halfway through a sweep
            edits = ", ".join(f"{k}={v!r}" for k, v in self.scenario_set)
            try:
                check_drive(scenario)
            except ScenarioError as exc:
                raise SourceError(f"scenario override(s) {edits}: {exc}") from None
        return scenario

    def load(self, seed: int) -> Recording:
        """The recording; simulated sources use ``seed``. Bad names and edits -> SourceError."""
        return self.cut(self.load_whole(seed))

    def load_whole(self, seed: int) -> Recording:
        """The recording before the frame window is applied."""
        if _is_bag(self.source):
            if self.edits_scenario:
                raise SourceError(f"source {self.source!r} is a ROS bag; n_cameras, set and "
                                  "detections apply to simulated scenarios only")
            return _load_bag(self.source)
        if self.source in REAL_DATASETS or _is_recording_dir(self.source):
            if self.edits_scenario:
                raise SourceError(f"source {self.source!r} is not a scenario; n_cameras, set "
                                  "and detections apply to simulated scenarios only")
            if self.source in REAL_DATASETS:
                return _real_loader(self.source)()
            return load_recording(self.source)
        return _simulate(self.scenario(), seed, self.detections == "images")

    def cut(self, recording: Recording) -> Recording:
        """``recording`` cut to this spec's frame window (unchanged without one)."""
        if self.window is None:
            return recording
        start, stop = self.window
        if stop > recording.n_frames:
            raise SourceError(f"window {start}:{stop} exceeds the {recording.n_frames} frames "
                              f"of {self.source}")
        return recording.window(start, stop)


def _is_bag(name: str) -> bool:
    from slacbench.datasets.rosbag_import import is_bag

    return is_bag(name)


def _load_bag(name: str) -> Recording:
    """A ROS bag as a source: its cameras found by :func:`rosbag_import.discover_topics`, and
    the rig (what a bag never holds) from ``<bag>.toml`` beside it when there is one."""
    from slacbench.datasets.rosbag_import import discover_topics, import_bag

    path = Path(name)
    rig_path = path.with_name(path.name + ".toml") if path.suffix in ("", ".db3") \
        else path.with_suffix(".toml")
    rig = load_scenario(rig_path) if rig_path.is_file() else None
    return import_bag(path, discover_topics(path), rig).recording


def _simulate(scenario: Scenario, seed: int, images: bool) -> Recording:
    if images:
        from slacbench.datasets.image_pipeline import simulate_with_images

        return simulate_with_images(scenario, seed)
    return simulate(scenario, seed)


__all__ = ["DETECTION_KINDS", "EDITABLE_SECTIONS", "IMAGES_SUFFIX", "REAL_DATASETS",
           "RecordingError", "SourceError", "SourceSpec", "source_names"]
