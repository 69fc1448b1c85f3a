"""The ``fipyseg`` command line.

Bad input gives one line on standard error naming the field and what is
allowed, and exit code 2; nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from . import plugins
from .errors import FipysegError, RunInterruptedError, SceneError, one_line
from .study import add_scheduler_option

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  #: Ctrl-C (128 + SIGINT)


def _say(kind: str, text: object) -> None:
    """One line on standard error: ``fipyseg: KIND: TEXT``."""
    sys.stderr.write(f"fipyseg: {kind}: {one_line(text)}\n")


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors in one line with exit code 2."""

    commands: dict[str, argparse.ArgumentParser]

    def error(self, message: str) -> None:  # noqa: D102 - argparse API
        _say("error", f"{message} (see {self.prog} --help)")
        raise SystemExit(EXIT_USAGE)


def _parser() -> _Parser:
    p = _Parser(prog="fipyseg", description="Segregation of binary granular mixtures during silo discharge.")
    p.add_argument("--version", action="version", version=f"fipyseg {_version()}", help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p.commands = sub.choices  # the commands' own parsers, by name (for their error messages)
    s = sub.add_parser(
        "scenes",
        help="list the preset scenes and geometries, or show one scene's resolved values",
        description="Without SCENE: the preset scenes and silo geometries. With SCENE: its values, every default "
        "resolved, as TOML (a scene file that 'fipyseg run' accepts).",
    )
    s.add_argument("scene", nargs="?", metavar="SCENE", help="a preset name or FILE.toml whose values to show")
    _resolution_option(s, "the resolution to resolve SCENE at")
    _set_option(s, "override a value of SCENE before it is shown, e.g. mixture.omega0=0.3")
    plugins.add_option(s)
    m = sub.add_parser(
        "mesh",
        help="write the mesh of a geometry or scene (.msh) and a picture of it (.png)",
        description="Mesh a geometry preset, the geometry of a preset scene (e.g. a discharge) or of a scene file, "
        "with --set to preview a custom geometry; nothing is run.",
    )
    m.add_argument("preset", metavar="NAME", help="a geometry preset, a preset scene or FILE.toml")
    m.add_argument("--out", required=True, type=Path, metavar="DIR", help=_OUT_HELP)
    _resolution_option(m, "cell size x2, x1 or x0.5")
    _set_option(m, "override a geometry value by its dotted path, e.g. geometry.cell_size=0.002")
    m.add_argument("--axisymmetric", action="store_true", help="mesh the (r, z) half plane")
    m.add_argument("--overwrite", action="store_true", help="replace the earlier result of fipyseg in DIR")
    r = sub.add_parser(
        "run",
        help="run a preset scene or a TOML scene file",
        description="Run a scene and write its results to a new folder (--out). "
        "'fipyseg scenes SCENE' shows the values a scene runs with.",
    )
    r.add_argument("scene", nargs="?", metavar="SCENE", help="preset name or FILE.toml (see 'fipyseg scenes')")
    r.add_argument("--out", type=Path, metavar="DIR", help=_OUT_HELP)
    r.add_argument("--resume", type=Path, metavar="DIR", help="continue the interrupted run into DIR")
    r.add_argument(
        "--calibration",
        type=Path,
        metavar="CAL_DIR",
        help="apply the values fitted by 'fipyseg calibrate --out CAL_DIR' (its fitted.toml; --set still wins)",
    )
    _resolution_option(r, "cell size x2, x1 or x0.5 of the scene's geometry")
    _set_option(r, "override a scene value by its dotted path, e.g. mixture.omega0=0.3")
    plugins.add_option(r)
    r.add_argument("--overwrite", action="store_true", help="replace an existing non-empty --out directory")
    r.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress (by default a bar on a terminal, otherwise a line every 5 s on standard error)",
    )
    c = sub.add_parser("compare-data", help="NRMSE of a discharge run's outlet curve against a reference curve")
    c.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    c.add_argument("reference", type=Path, metavar="REFERENCE.csv", help="columns mass_discharged,normalized_fines")
    c.add_argument(
        "--force", action="store_true", help="replace a different comparison_<REFERENCE>.json already in RUN_DIR"
    )
    _calibrate_parser(sub)
    from .convergence import add_parser as add_convergence_parser

    add_convergence_parser(sub)
    from .compare import add_parser as add_compare_parser

    add_compare_parser(sub)
    from .stress import add_parser as add_stress_parser

    add_stress_parser(sub)
    return p


_OUT_HELP = "a new folder for the results (never the current folder); written only when the command has finished"


def _version() -> str:
    """The installed package's version (``unknown`` in a source tree that is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fipyseg")
    except PackageNotFoundError:
        return "unknown"


def _resolution_option(parser: argparse.ArgumentParser, what: str, default: str = "default") -> None:
    """``--resolution``: None when not given, so that a scene's recorded resolution can be kept."""
    parser.add_argument(
        "--resolution",
        default=None,
        choices=("coarse", "default", "fine"),
        help=f"{what} (default {default!r}, or the scene.resolution a scene file records)",
    )


def _set_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE", help=what)


def _calibrate_parser(sub: argparse._SubParsersAction) -> None:
    from .calibrate import DEFAULT_BOUNDS, DEFAULT_MAX_EVALUATIONS, DEFAULT_XTOL

    k = sub.add_parser(
        "calibrate",
        help="fit a constant K per case to reference outlet curves, then the line K(omega0) = a + b omega0",
        description="Each evaluation is a whole run of the case with segregation.k_law_params.value = K, "
        "written to DIR/runs/<case>/K_<K>/; the search is over ln|K| (runs use K = -|K|: fines move down).",
    )
    k.add_argument(
        "--case",
        dest="cases",
        action="append",
        default=[],
        metavar="SCENE=REFERENCE.csv",
        help="a discharge scene (preset or FILE.toml) and its reference curve; repeat for more cases",
    )
    k.add_argument("--cases", dest="case_file", type=Path, metavar="FILE.toml", help="[[case]] tables (see the docs)")
    k.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="a new folder for the calibration (never the current folder)",
    )
    _resolution_option(k, "the resolution of every run", default="coarse")
    _set_option(k, "override a scene value of every case, e.g. discharge.stop_fraction=0.5")
    k.add_argument(
        "--bounds",
        nargs=2,
        type=float,
        default=list(DEFAULT_BOUNDS),
        metavar=("KMIN", "KMAX"),
        help=f"search range of |K|, 0 < KMIN < KMAX (default: {DEFAULT_BOUNDS[0]:g} {DEFAULT_BOUNDS[1]:g})",
    )
    k.add_argument("--xtol", type=float, default=DEFAULT_XTOL, help=f"relative tolerance on K (default {DEFAULT_XTOL})")
    k.add_argument(
        "--max-evaluations",
        type=int,
        default=DEFAULT_MAX_EVALUATIONS,
        metavar="N",
        help=f"at most N runs per case (default {DEFAULT_MAX_EVALUATIONS})",
    )
    k.add_argument("--jobs", type=int, metavar="N", help="parallel processes (default: min(cases, CPU count))")
    add_scheduler_option(k)
    k.add_argument("--force", action="store_true", help="replace an existing calibration folder DIR")
    k.add_argument(
        "--fit-unconverged", action="store_true", help="fit K(omega0) through every case, not only converged ones"
    )
    k.add_argument("--no-progress", action="store_true", help="no progress bars or lines")
    plugins.add_option(k)


def _scenes(args: argparse.Namespace) -> int:
    from .geometry import list_geometry_presets
    from .scene import MESH_ONLY_PRESETS, SCENE_PRESETS, dump_toml, load_scene

    if args.scene is not None:
        assignments = [*plugins.command_line_assignments(args.plugins), *args.assignments]
        scene = load_scene(args.scene, assignments, args.resolution)
        header = (
            f"the scene {args.scene} with every default resolved (resolution {scene.resolution});\n"
            "run it with: fipyseg run FILE.toml --out DIR"
        )
        print(dump_toml(scene.data, header=header), end="")
        return 0
    if args.assignments or args.plugins or args.resolution is not None:
        raise SceneError("scenes", "--set, --plugin and --resolution need a SCENE whose values to show")

    print("runnable scenes (fipyseg run NAME --out DIR):")
    for name, data in SCENE_PRESETS.items():
        print(f"  {name:<24} {data['scene']['description']}")
    geo = list_geometry_presets()
    print("silo geometries (fipyseg mesh NAME --out DIR; their discharges are the NAME-r...-w... scenes):")
    for name in MESH_ONLY_PRESETS:
        print(f"  {name:<16} {geo[name]}")
    return 0


def _mesh(args: argparse.Namespace) -> int:
    from .geometry import make_mesh, plot_mesh
    from .outdir import check_target, staged_output

    name, geometry, resolution = _mesh_geometry(args)
    out = check_target(args.out, args.overwrite)
    with staged_output(out, args.overwrite, "mesh") as stage:
        silo = make_mesh(geometry, stage, filename=f"{name}.msh")
        plot_mesh(silo, stage / f"{name}.png", title=f"{name} ({resolution})")
    print(silo.report())
    print(f"mesh: {out / (name + '.msh')}\npicture: {out / (name + '.png')}")
    return 0


def _mesh_geometry(args: argparse.Namespace) -> tuple[str, Any, str]:
    """What ``fipyseg mesh`` meshes: the file name stem, the geometry and its resolution.

    ``NAME`` is a geometry preset, a preset scene (its geometry) or a scene
    file; ``--set`` overrides values of the geometry (or of the scene).
    """
    from .geometry import list_geometry_presets
    from .geometry.presets import preset_info
    from .scene import SCENE_PRESETS, apply_assignments, load_scene, validate_geometry

    name = args.preset
    presets = list_geometry_presets()
    if name in presets and not args.assignments:
        resolution = args.resolution or "default"
        try:
            info = preset_info(name, resolution, True if args.axisymmetric else None)
        except ValueError as exc:
            raise SceneError("--axisymmetric", str(exc)) from None
        return name, info.geometry, resolution
    if name not in presets and name not in SCENE_PRESETS and not (name.endswith(".toml") or Path(name).exists()):
        raise SceneError(
            "NAME", f"unknown geometry or scene {name!r} (geometries: {', '.join(presets)}; scenes: 'fipyseg scenes')"
        )
    axisymmetric = ["geometry.axisymmetric=true"] if args.axisymmetric else []
    if name in presets and name not in SCENE_PRESETS:  # a silo geometry: its [geometry] table alone
        data = apply_assignments({"geometry": {"preset": name}}, [*args.assignments, *axisymmetric])
        other = sorted(set(data) - {"geometry", "scene"})
        if other:
            raise SceneError("--set", f"the geometry preset {name!r} takes geometry.* values only, got {other[0]}")
        geometry, resolution = validate_geometry(data, args.resolution)
        return name, geometry, resolution
    scene = load_scene(name, [*args.assignments, *axisymmetric], args.resolution)
    stem = name if name in SCENE_PRESETS else (Path(name).stem or "mesh")
    return stem, scene.geometry, scene.resolution


def _run(args: argparse.Namespace) -> int:
    from .runner import check_output_dir, resume_scene, run_scene
    from .scene import load_scene

    progress = not args.no_progress  # a bar on a terminal, otherwise a line every few seconds
    if args.resume is not None:
        given = (args.scene, args.out, args.assignments, args.plugins, args.calibration)
        if any(given) or args.resolution is not None:
            raise SceneError("--resume", "takes only the run folder (the scene is the one the run started with)")
        out = args.resume
        summary = resume_scene(out, progress=progress)
    else:
        if args.scene is None or args.out is None:
            raise SceneError("run", "needs a scene (preset or FILE.toml) and --out DIR, or --resume DIR")
        out = args.out
        assignments = [*plugins.command_line_assignments(args.plugins), *args.assignments]
        scene = load_scene(args.scene, assignments, args.resolution)
        if args.calibration is not None:  # the fitted values first: a --set of the same key wins
            from .calibrate import calibration_assignments

            fitted = calibration_assignments(args.calibration, args.scene, scene.mixture.omega0)
            scene = load_scene(args.scene, [*fitted, *assignments], args.resolution)
        for warning in scene.warnings:  # also in summary.json
            _say("warning", warning)
        check_output_dir(out, args.overwrite)
        summary = run_scene(scene, out, overwrite=args.overwrite, progress=progress)
    name = one_line(summary["scene"])
    line = f"{name}: {summary['steps']} steps on {summary['cells']} cells in {summary['runtime_s']:.1f} s"
    if "fines_conservation_error" in summary:
        line += f"; fines conservation error {summary['fines_conservation_error']:.2e}"
    if "ghia_rms_u" in summary:
        line += f"; RMS of u against Ghia et al. {summary['ghia_rms_u']:.4f}"
    if "shape_error_l1" in summary:
        line += f"; area error {summary['area_error']:.2e}, L1 shape error {summary['shape_error_l1']:.3e} m^2"
    print(line)
    if "outlet" in summary:
        print(discharge_line(summary))
    print(f"results are in {out}")
    return 0


def discharge_line(summary: dict[str, Any]) -> str:
    """Lines on a discharge's outcome: the outlet curve, then the flow regime and why the run stopped.

    A third line counts the flow updates left unconverged (``time.flow_sweeps``), if any.
    """
    o = summary["outlet"]
    outlet = f"outlet: {o['samples']} sample{'' if o['samples'] == 1 else 's'}"
    if o["samples"]:
        outlet += (
            f", normalised fines {o['min_normalized_fines']:.2f} to {o['max_normalized_fines']:.2f}, largest"
            f" deviation from 1 {o['max_abs_deviation']:.2f} at {o['max_deviation_at']:.0%} discharged"
        )
    regime = []
    if summary["stagnant_fraction_25"] is not None:
        regime.append(f"stagnant share at 25 % discharged {summary['stagnant_fraction_25']:.2f}")
        if summary["stagnant_fraction_25_bin"] is not None:
            regime[-1] += f" ({summary['stagnant_fraction_25_bin']:.2f} against the bin's descent speed)"
    regime.append(f"stopped: {summary['stop_reason']}")
    lines = [outlet, "; ".join(regime)]
    unconverged = summary.get("unconverged_flow_updates") or 0
    if unconverged:
        flow = f"flow updates: {unconverged} of {summary.get('flow_updates', unconverged)} left unconverged"
        ratio, worst = summary.get("worst_flow_residual_ratio") or 0.0, summary.get("worst_flow_residual_submodel")
        if ratio > 0:
            times = f"{ratio:.2g}" if ratio < 10 else f"{ratio:.0f}"
            flow += f" (worst residual {times}x its tolerance{f', {worst}' if worst else ''})"
        else:  # only the first update, which starts the flow from rest
            flow += " (the first, which starts the flow from rest)"
        lines.append(flow)
    return "\n".join(lines)


def _compare(args: argparse.Namespace) -> int:
    from .analysis.curves import compare_curves, read_curve, read_outlet
    from .output import json_text

    outlet = args.run_dir / "outlet.csv"
    if not outlet.is_file():
        raise SceneError("RUN_DIR", f"{str(args.run_dir)!r} holds no outlet.csv (is it a finished discharge run?)")
    if not args.reference.is_file():
        raise SceneError("REFERENCE.csv", f"file {str(args.reference)!r} does not exist")
    try:
        ref_x, ref_y = read_curve(args.reference)
    except ValueError as exc:
        raise SceneError("REFERENCE.csv", str(exc)) from None
    try:
        rows = read_outlet(outlet)
    except ValueError as exc:
        raise SceneError("RUN_DIR", str(exc)) from None
    if not rows:
        raise SceneError("RUN_DIR", f"{str(outlet)!r} holds no samples")
    scores = compare_curves(rows, ref_x, ref_y)
    result = {
        "run": str(args.run_dir.resolve()),
        "reference": str(args.reference.resolve()),
        **scores,
        "reference_points": int(ref_x.size),
        "simulated_samples": len(rows),
        "abscissa": "simulated sample midpoints, interpolated at the reference abscissae; nrmse_percent over all "
        "reference points (beyond the last sample its value is held), nrmse_covered_percent over the covered ones",
    }
    out = args.run_dir / f"comparison_{args.reference.stem}.json"
    text = json_text(result)
    if out.exists() and not args.force and out.read_text(errors="replace") != text:
        raise SceneError("RUN_DIR", f"{str(out)!r} holds another comparison; give --force to replace it")
    out.write_text(text)
    if scores["warning"]:
        _say("warning", scores["warning"])
    print(f"NRMSE = {scores['nrmse_percent']:.1f} % over {ref_x.size} reference points ({out})")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from .calibrate import calibrate, parse_case, read_case_file, summary_lines
    from .scene import recorded_resolution
    from .study import scheduler_executor

    resolution = args.resolution or "coarse"
    args.assignments = [*plugins.command_line_assignments(args.plugins), *args.assignments]
    cases = [parse_case(text, args.assignments, resolution) for text in args.cases]
    if args.case_file is not None:
        cases += read_case_file(args.case_file, args.assignments, resolution)
    if args.resolution is None:  # coarse, unless a case's scene file records its own
        cases = [
            dataclasses.replace(c, resolution=recorded_resolution(c.scene, list(c.assignments)) or resolution)
            for c in cases
        ]
    if args.no_progress:
        progress = "none"
    else:
        progress = "rich" if sys.stderr.isatty() else "lines"
    try:
        with scheduler_executor(args.scheduler) as (executor, _):
            result = calibrate(
                cases,
                args.out,
                bounds=args.bounds,
                xtol=args.xtol,
                max_evaluations=args.max_evaluations,
                jobs=args.jobs,
                force=args.force,
                fit_unconverged=args.fit_unconverged,
                progress=progress,
                executor=executor,
            )
    except KeyboardInterrupt:
        if not (args.out / "settings.json").is_file():
            raise
        sys.stderr.write(f"fipyseg: interrupted; the runs made so far are listed in {args.out / 'evaluations.csv'}\n")
        return 130
    print("\n".join(summary_lines(result)))
    return 0


def _terminate_as_interrupt(signum: int, frame: Any) -> None:
    """SIGTERM (a scheduler ending a job, ``kill``) is handled like Ctrl-C: a checkpoint kept, nothing half-written."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fipyseg`` console script; returns the exit code.

    Called as the console script (``argv`` None, in the main thread),
    SIGTERM is handled like Ctrl-C.
    """
    if argv is None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # reported by the command's own parser, which names the command's help
        parser.commands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        if args.command == "scenes":
            return _scenes(args)
        if args.command == "mesh":
            return _mesh(args)
        if args.command == "compare-data":
            return _compare(args)
        if args.command == "calibrate":
            return _calibrate(args)
        if args.command == "convergence":
            from .convergence import main as convergence_main

            return convergence_main(args)
        if args.command == "compare":
            from .compare import main as compare_main

            return compare_main(args)
        if args.command == "stress":
            from .stress import main as stress_main

            return stress_main(args)
        return _run(args)
    except SceneError as exc:
        _say("error", exc)
        return EXIT_USAGE
    except RunInterruptedError as exc:  # stopped with a checkpoint: the message says how to continue
        sys.stderr.write(f"fipyseg: {one_line(exc)}\n")
        return exc.exit_code
    except FipysegError as exc:
        _say("failed", exc)
        return 1
    except OSError as exc:  # a disk that fills, a folder removed under a run: one line, not a traceback
        where = f": {exc.filename}" if exc.filename else ""
        _say("failed", f"{exc.strerror or exc}{where}")
        return 1
    except KeyboardInterrupt:
        if args.command == "run":
            sys.stderr.write("fipyseg: interrupted before the first checkpoint; nothing resumable was kept\n")
        else:
            sys.stderr.write("fipyseg: interrupted\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
