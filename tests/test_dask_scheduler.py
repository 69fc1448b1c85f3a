"""Studies on a Dask cluster (``--scheduler``): the same tables as the local pool; an unreachable scheduler refused."""

from __future__ import annotations

import csv

import pytest
from cli_errors import one_line_error

from fipyseg.cli import main

distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed ('fipyseg[dask]')")

STUDY = ["convergence", "sheared-column", "--vary", "mesh", "--levels", "3", "--resolution", "coarse", "--no-progress"]
TIMED = {"wall_s"}


def _table(path):
    return [{k: v for k, v in row.items() if k not in TIMED} for row in csv.DictReader(path.open())]


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


@pytest.mark.slow
def test_a_study_on_a_local_cluster_gives_the_local_pool_table(tmp_path, cluster):
    pool, dask = tmp_path / "pool", tmp_path / "dask"
    assert main([*STUDY, "--out", str(pool), "--jobs", "2"]) == 0
    assert main([*STUDY, "--out", str(dask), "--scheduler", cluster.scheduler_address]) == 0
    assert _table(dask / "convergence.csv") == _table(pool / "convergence.csv")
    assert len(_table(dask / "convergence.csv")) == 3


@pytest.mark.slow  # the client waits for its connection timeout
def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(capsys, tmp_path):
    out = tmp_path / "s"
    one_line_error(capsys, [*STUDY, "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"], "--scheduler", "reach")
    assert not out.exists()


@pytest.mark.slow
def test_a_calibration_on_a_local_cluster_gives_the_local_one(tmp_path, cluster):
    from test_calibrate import CHEAP, QUIET_RUN  # the calibration tests' CHEAP discharge

    from fipyseg.calibrate import outlet_curve
    from fipyseg.runner import run_scene
    from fipyseg.scene import load_scene

    scene = "short-funnel-r4.3-w0.20"
    truth = load_scene(scene, [*CHEAP, *QUIET_RUN, "segregation.k_law_params.value=-3.0"], "coarse")
    run_scene(truth, tmp_path / "truth")
    x, y = outlet_curve(tmp_path / "truth")
    reference = tmp_path / "reference.csv"
    reference.write_text(
        "mass_discharged,normalized_fines\n" + "".join(f"{a},{b}\n" for a, b in zip(x, y, strict=True))
    )
    argv = [
        "calibrate",
        "--case",
        f"{scene}={reference}",
        "--bounds",
        "0.5",
        "20",
        "--xtol",
        "0.05",
        "--max-evaluations",
        "8",
        "--no-progress",
        *(w for s in CHEAP for w in ("--set", s)),
    ]
    assert main([*argv, "--out", str(tmp_path / "pool"), "--jobs", "1"]) == 0
    assert main([*argv, "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address]) == 0
    columns = ("case", "K_best", "nrmse_best", "evaluations", "converged")
    pool = [{k: r[k] for k in columns} for r in csv.DictReader((tmp_path / "pool" / "calibration.csv").open())]
    dask = [{k: r[k] for k in columns} for r in csv.DictReader((tmp_path / "dask" / "calibration.csv").open())]
    assert dask == pool and float(pool[0]["K_best"]) == pytest.approx(-3.0, rel=0.1)
    drop = {"wall_s"}
    evaluations = [
        [
            {k: v for k, v in r.items() if k not in drop}
            for r in csv.DictReader((tmp_path / d / "evaluations.csv").open())
        ]
        for d in ("pool", "dask")
    ]
    assert evaluations[0] == evaluations[1]
