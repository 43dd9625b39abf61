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


@pytest.fixture(scope="module")
def one_thread():
    """Numba on one thread for a module's tests: the 2-core machine is shared, and on tiny grids
    parallel kernels wait for a second core far longer than they compute (results do not depend
    on the thread count). Use with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


@pytest.fixture
def bad_input(capsys):
    """``bad_input(argv, out)``: ``moire argv`` exits 2 with one line on stderr, no traceback,
    and leaves neither ``out`` nor its partial file; returns the message."""
    from moire.cli import main

    def check(argv, out):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert not out.exists() and not out.with_name(out.name + ".partial").exists()
        return err

    return check
