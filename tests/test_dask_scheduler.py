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
