"""Reference docs of every setting, generated from the fields' declarations.

Each section is a ``(title, config class)`` pair rendered by
:func:`slacbench.core.settings.reference_table` (name, type, unit, default, allowed values,
doc). :func:`estimator_sections` gives one section per built-in estimator of
:mod:`slacbench.estimators.registry` (plugins are left out, so the committed file does not
depend on what else is installed); more tables join through :data:`SECTIONS` (append a pair,
or call :func:`register`) or the ``sections`` argument of :func:`render`.

The sweep file's tables (:mod:`slacbench.eval.plan`, :mod:`slacbench.eval.report`) are a page
of their own, :func:`render_sweep_file`, from :data:`SWEEP_FILE_SECTIONS` (``register(title,
cls, page="sweep-file.md")`` adds one). :data:`PAGES` names every page.

The committed copies are ``docs/reference/settings.md`` and ``docs/reference/sweep-file.md``; a
test checks they are what :func:`render` and :func:`render_sweep_file` give. Rewrite them after
changing a declaration (from the repository root)::

    python -m slacbench.eval.reference --out docs/reference/settings.md
    python -m slacbench.eval.reference --page sweep-file.md --out docs/reference/sweep-file.md
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from slacbench.core.settings import field_specs, reference_table
from slacbench.estimators import registry

#: The command that regenerates the committed file.
REGENERATE = "python -m slacbench.eval.reference --out docs/reference/settings.md"


def regenerate(page: str) -> str:
    """The command that regenerates the committed copy of ``page`` (a name of :data:`PAGES`)."""
    if page == "settings.md":
        return REGENERATE
    return f"python -m slacbench.eval.reference --page {page} --out docs/reference/{page}"

#: Sections beyond the estimators' (scenario or data-set configs): ``(title, config class)``
#: pairs, rendered after the estimators in this order.
SECTIONS: list[tuple[str, type]] = []


def _scenario_sections() -> list[tuple[str, type]]:
    """The scenario file's tables (``datasets/scenario.py``, ``[building]``, ``[render]``,
    ``[detection]``) and the bag import's topics (``slac import-bag``)."""
    from slacbench.core.occupancy import Doorway, MapConfig
    from slacbench.datasets import scenario as sc
    from slacbench.datasets.building import BuildingConfig
    from slacbench.datasets.detector import DetectorConfig
    from slacbench.datasets.laser import LaserConfig
    from slacbench.datasets.render import RenderConfig
    from slacbench.datasets.rosbag_import import BagTopics

    tables = [("[room]", sc.RoomConfig), ("[room] furniture (each box)", sc.Box),
              ("[robot]", sc.RobotConfig), ("[odometry]", sc.OdometryConfig),
              ("[cameras]", sc.CamerasConfig), ("[cameras] mounts (each camera)", sc.CameraMount),
              ("[prior]", sc.PriorConfig), ("[beacons]", sc.BeaconsConfig),
              ("[people]", sc.PeopleConfig), ("[bump]", sc.BumpConfig),
              ("[clocks]", sc.ClocksConfig), ("[wheels]", sc.WheelsConfig),
              ("[kidnap]", sc.KidnapConfig), ("[building]", BuildingConfig),
              ("[laser]", LaserConfig), ("[map]", MapConfig),
              ("[map] doorways (each gap)", Doorway),
              ("[render]", RenderConfig), ("[detection]", DetectorConfig)]
    return [(f"scenario `{title}`", cls) for title, cls in tables] + [
        ("`slac import-bag` topics (BagTopics)", BagTopics)]


SECTIONS.extend(_scenario_sections())

#: The sweep file's tables, ``(title, config class)`` pairs in the order the page lists them.
SWEEP_FILE_SECTIONS: list[tuple[str, type]] = []


def _sweep_file_sections() -> list[tuple[str, type]]:
    """Every table of a sweep file (``slac sweep``, ``slac report``), outermost first."""
    from slacbench.eval import plan, report

    return [("The top-level table", plan.SweepTable), ("`[[study]]`", plan.Study),
            ("A source table (an entry of a study's `sources`)", plan.SourceTable),
            ("`[quick]` (what `--quick` changes)", plan.QuickSettings),
            ("`[report]`", report.ReportTable),
            ("A report column (an entry of `columns`)", report.Column),
            ("`[[report.section]]`", report.Section)]


SWEEP_FILE_SECTIONS.extend(_sweep_file_sections())

_HEADER = f"""# Settings reference

Generated from the declarations of the config classes (`slacbench.core.settings`) by
`{REGENERATE}`; do not edit by hand.

An estimator's settings are set with `slac run ... --set key=value` (and a sweep's `params`).
Units: m, rad, deg, px, s; `1` is dimensionless. Types: `bool` reads `true`/`false` (also
`yes`/`no`, `on`/`off`, `1`/`0`); `tuple[int, ...]` and `tuple[float, ...]` read as
comma-separated values (`--set cloud_updates=0,5,9`, empty for none); `X | None` also reads
`none`. "finite" means NaN and +-inf are refused. A value outside what is allowed is an error
naming the setting, its bound and the value. A config with presets also takes
`--set preset=NAME`, which starts from that complete config before the other keys apply.
"""


def register(title: str, cls: type, page: str = "settings.md") -> None:
    """Add the section ``(title, cls)`` to :data:`SECTIONS` (``page="sweep-file.md"``:
    :data:`SWEEP_FILE_SECTIONS`)."""
    {"settings.md": SECTIONS, "sweep-file.md": SWEEP_FILE_SECTIONS}[page].append((title, cls))


def estimator_sections() -> list[tuple[str, type]]:
    """``(title, config class)`` of every built-in registered estimator, by name."""
    out = []
    for name in registry.available():
        est = registry.load(name)
        if est.__module__.split(".")[0] != "slacbench":
            continue  # a plugin: documented by its own package
        out.append((f"`{name}` ({est.__name__}, config `{est.config_type.__name__}`)",
                    est.config_type))
    return out


def render(sections: Iterable[tuple[str, type]] | None = None) -> str:
    """The Markdown reference: the header, then per section its title, presets and table
    (by default the estimators' sections and then :data:`SECTIONS`)."""
    chosen = list(sections) if sections is not None else [*estimator_sections(), *SECTIONS]
    return _page(_HEADER, chosen)


_SWEEP_FILE_HEADER = f"""# Sweep file reference

Generated from the declarations of the sweep file's tables (`slacbench.eval.plan`,
`slacbench.eval.report`, declared with `slacbench.core.settings`) by
`{regenerate("sweep-file.md")}`;
do not edit by hand. The estimators' settings a study's `params` sets are in
[settings.md](settings.md).

`slac sweep`, `slac report` and `slac baseline` read a sweep file (`reports/default.toml` is
one) through these declarations: a key a table does not declare is an error naming it and the
table and listing the valid keys, and so is a value of the wrong type or outside what is
allowed. Types: `str`, `int`, `float` and `bool` are TOML's string, integer, float and boolean
(an integer is taken where a float is asked, and an integral float where an integer is);
`array of ...` is a TOML array, `table` a TOML table. A default of `()` is an empty array or
table; `none` means the key is not set, and the meaning says what happens then.
"""


def render_sweep_file(sections: Iterable[tuple[str, type]] | None = None) -> str:
    """The Markdown reference of the sweep file's tables (by default
    :data:`SWEEP_FILE_SECTIONS`)."""
    return _page(_SWEEP_FILE_HEADER,
                 list(sections) if sections is not None else SWEEP_FILE_SECTIONS)


def _page(header: str, sections: Sequence[tuple[str, type]]) -> str:
    parts = [header]
    for title, cls in sections:
        parts.append(f"## {title}\n")
        presets = _presets_text(cls)
        if presets:
            parts.append(presets)
        parts.append(reference_table(cls))
    return "\n".join(parts)


def _presets_text(cls: type) -> str:
    presets = getattr(cls, "presets", None)
    found = presets() if callable(presets) else {}
    if not found:
        return ""
    default = cls()
    lines = ["Presets (`--set preset=NAME`):", ""]
    for name, config in found.items():
        changed = [f"`{spec.name}={_text(getattr(config, spec.name))}`"
                   for spec in field_specs(cls)
                   if getattr(config, spec.name) != getattr(default, spec.name)]
        lines.append(f"- `{name}`: " + (", ".join(changed) if changed else "the defaults"))
    return "\n".join(lines) + "\n"


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return str(value)


#: Every generated page of ``docs/reference/``: its file name and what renders it.
PAGES: dict[str, Callable[[], str]] = {"settings.md": render, "sweep-file.md": render_sweep_file}


def main(argv: Sequence[str] | None = None) -> int:
    """Print a reference page, write it to ``--out``, or check that file (exit 1 if stale)."""
    parser = argparse.ArgumentParser(prog="python -m slacbench.eval.reference",
                                     description="The settings reference as Markdown.")
    parser.add_argument("--page", choices=sorted(PAGES), default="settings.md",
                        help="which page (default: settings.md)")
    parser.add_argument("--out", type=Path, help="write it to this file (default: stdout)")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if the --out file differs from the declarations")
    args = parser.parse_args(argv)
    text = PAGES[args.page]()
    if args.out is None:
        if args.check:
            parser.error("--check needs --out")
        sys.stdout.write(text)
        return 0
    if args.check:
        if not args.out.is_file() or args.out.read_text() != text:
            print(f"{args.out} is out of date; run `{regenerate(args.page)}`", file=sys.stderr)
            return 1
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
