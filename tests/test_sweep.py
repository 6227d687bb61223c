"""Sweeps: the same results with 1 and 2 workers, and on a dask.distributed LocalCluster."""

import concurrent.futures

import pytest

from mecanum_mpc import sweep

TIMING = ("solve_time_ms", "step_time_ms", "steps_over_period")  # clock-dependent


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def cases():
    base = dict(duration=2.0)
    return sweep.matrix(["lemniscate", "circle"], ["nominal", "noise"], ["mpc", "pi"], **base)


@pytest.fixture(scope="module")
def serial(cases):
    with concurrent.futures.ProcessPoolExecutor(1) as pool:
        return sweep.run(cases, executor=pool)


def test_matrix_is_the_full_product(cases):
    assert len(cases) == 8
    assert {(c.trajectory, c.label, c.controller) for c in cases} == {
        (t, k, c) for t in ("lemniscate", "circle") for k in ("nominal", "noise") for c in ("mpc", "pi")
    }
    with pytest.raises(ValueError, match="condition 'windy' is not one of"):
        sweep.matrix(["circle"], ["windy"])


def test_two_workers_give_identical_results(cases, serial):
    with concurrent.futures.ProcessPoolExecutor(2) as pool:
        parallel = sweep.run(cases, executor=pool)
    assert _strip(parallel) == _strip(serial)
    assert all(r["failures"] == 0 for r in serial)
    noisy = [r for r in serial if r["label"] == "noise"]
    quiet = [r for r in serial if r["label"] == "nominal"]
    assert all(a["rmse_position"] != b["rmse_position"] for a, b in zip(noisy, quiet))


def test_dask_local_cluster_gives_identical_results(cases, serial):
    distributed = pytest.importorskip("distributed", reason="the [distributed] extra is not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            rows = sweep.run(cases, executor=client.get_executor())
    assert _strip(rows) == _strip(serial)


def test_monte_carlo_is_seeded():
    base = sweep.Case(controller="pi", duration=1.0)
    a, b = sweep.monte_carlo(base, 5, seed=3), sweep.monte_carlo(base, 5, seed=3)
    assert a == b
    for c in a:
        for field, factor in c.plant_scale:
            assert 0.7 <= factor <= 1.3
    assert sweep.monte_carlo(base, 5, seed=4) != a
    with pytest.raises(ValueError, match="n=0"):
        sweep.monte_carlo(base, 0)


def test_progress_is_reported(cases):
    seen = []
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        sweep.run(cases[:2], executor=pool, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(1, 2), (2, 2)]
