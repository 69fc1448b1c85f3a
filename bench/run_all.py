"""Run every benchmark script of bench/ and let each rewrite its section of docs/performance.md.

``make bench`` calls this. A benchmark is a file ``bench/bench_<name>.py``
that accepts ``--out MARKDOWN`` (the file whose own section it replaces) and
``--json FILE`` (its raw results); it is run in its own process, from the
repository root, with the interpreter running this script, ``OMP_NUM_THREADS=1``
unless set otherwise and that interpreter's directory first on PATH (FiPy
calls the ``gmsh`` executable installed next to it).

Examples::

    .venv/bin/python bench/run_all.py                 # all benchmarks
    .venv/bin/python bench/run_all.py --only species  # one of them
    .venv/bin/python bench/run_all.py --only flow     # the flow solver's sweep (docs/flow_formulations.md)
    .venv/bin/python bench/run_all.py --list
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent
DEFAULT_OUT = ROOT / "docs" / "performance.md"
DEFAULT_RESULTS = BENCH_DIR / "results"
#: benchmarks whose report is a section of another page than performance.md (the flow solver's
#: benchmarks report on the page of the flow solver's numerics)
OWN_PAGES = {
    "flow": ROOT / "docs" / "flow_formulations.md",
    "flow_formulations": ROOT / "docs" / "flow_formulations.md",
    "segregated": ROOT / "docs" / "flow_formulations.md",
    # writes the files docs/performance.md and docs/verification.rst include
    "convergence": ROOT / "docs" / "generated",
}


def discover() -> dict[str, Path]:
    """The benchmark scripts of bench/, by name (``bench_<name>.py`` -> ``name``), in name order."""
    return {p.stem.removeprefix("bench_"): p for p in sorted(BENCH_DIR.glob("bench_*.py"))}


def bench_env() -> dict[str, str]:
    """The environment of a benchmark process."""
    env = dict(os.environ)
    bin_dir = str(Path(sys.executable).parent)  # not resolved: a venv's bin, not the base interpreter's
    env["PATH"] = os.pathsep.join([bin_dir, env.get("PATH", "")])
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("MPLBACKEND", "Agg")
    env["FIPYSEG_BENCH_DRIVER"] = "bench/run_all.py (make bench)"
    return env


def _rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def run_one(name: str, script: Path, out: Path, results: Path) -> tuple[int, float]:
    """Run one benchmark script; return its exit code and wall time (s)."""
    out = OWN_PAGES.get(name, out)
    cmd = [sys.executable, _rel(script), "--out", _rel(out), "--json", _rel(results / f"{name}.json")]
    print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
    start = time.perf_counter()
    code = subprocess.run(cmd, cwd=ROOT, env=bench_env(), check=False).returncode
    return code, time.perf_counter() - start


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help="Markdown file to update (default: docs/performance.md)"
    )
    p.add_argument(
        "--results-dir",
        type=Path,
        default=DEFAULT_RESULTS,
        help="folder of the raw JSON results (default: bench/results)",
    )
    p.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks (names as in --list)")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmarks; exit code 1 if any failed."""
    args = parse_args(argv)
    scripts = discover()
    if args.list:
        for name, script in scripts.items():
            print(f"{name:12s} {_rel(script)}")
        return 0
    if args.only:
        unknown = sorted(set(args.only) - set(scripts))
        if unknown:
            print(f"unknown benchmark(s): {', '.join(unknown)}; known: {', '.join(scripts)}", file=sys.stderr)
            return 2
        scripts = {name: scripts[name] for name in args.only}
    if not scripts:
        print(f"no bench_*.py scripts in {BENCH_DIR}", file=sys.stderr)
        return 1
    args.results_dir.mkdir(parents=True, exist_ok=True)
    outcome = {name: run_one(name, script, args.out, args.results_dir) for name, script in scripts.items()}
    print("\n== summary")
    for name, (code, wall) in outcome.items():
        print(f"{name:12s} {'ok' if code == 0 else f'FAILED (exit {code})':18s} {wall:7.1f} s")
    failed = [name for name, (code, _) in outcome.items() if code != 0]
    pages = sorted({_rel(OWN_PAGES.get(name, args.out)) for name in outcome if name not in failed})
    print(f"{', '.join(pages) or 'nothing'} updated by {len(outcome) - len(failed)} of {len(outcome)} benchmarks")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
