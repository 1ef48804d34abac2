"""The generated path (CVXPY to C) conforms to the benchmark's row schema and gives the
reference's first inputs (no timing asserted)."""

import math

import pytest

pytest.importorskip("cvxpy")
pytest.importorskip("osqp")

from tinympc import bench  # noqa: E402
from tinympc.bench import common, cvxpygen_path, report  # noqa: E402

EXTRA = ("first_call_time", "engine_time_median", "adapter_time_median")


@pytest.fixture(scope="module")
def rows():
    options = bench.parse_args(["--quick", "--families", "quadrotor", "--steps", "8",
                                "--eps", "1e-4", "--path", "cvxpygen", "--quiet"])
    assert list(options.paths) == ["cvxpygen"]
    return cvxpygen_path.run(options, report.Progress(enabled=False))


def test_rows_have_the_schema_and_the_references_answers(rows):
    assert [r["solver"] for r in rows] == ["tinympc", "osqp"]
    gen, osqp = rows
    for r in rows:
        assert set(common.ROW_KEYS) <= set(r) and set(EXTRA) <= set(r)
        assert r["path"] == "cvxpygen" and r["problem"] == "quadrotor"
        assert r["steps"] == 8 and len(r["step_times"]) == 7
        assert all(math.isfinite(r[k]) for k in EXTRA)
        assert r["unsolved"] == 0
    assert gen["engine"] == "generated C" and gen["generate_time"] > 0
    assert 0 < gen["engine_time_median"] < gen["time_median"]
    assert gen["u0_err_max"] < 1e-6                      # polished: the reference's inputs
    assert osqp["engine"].startswith("osqp")


def test_the_path_is_listed_and_its_ratio_is_reported(rows):
    assert "cvxpygen" in bench.PATHS
    table = report.extras_markdown(rows)
    line = next(ln for ln in table.splitlines() if ln.startswith("| cvxpygen | quadrotor | tinympc"))
    assert float(line.rstrip(" |").rsplit("|", 1)[1]) > 0          # TinyMPC/OSQP filled in
