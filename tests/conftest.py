"""Fixtures shared by several test modules."""

import pytest


@pytest.fixture(scope="session")
def scheduler():
    """A 2-worker Dask LocalCluster on loopback (processes, one thread each), shared by the tests."""
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=":0", env={"NUMBA_NUM_THREADS": "1"}, silence_logs=40)
    yield cluster.scheduler_address
    cluster.close()
