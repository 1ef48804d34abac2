"""The benchmark harness: problems, reference, closed loop, rows, table, plots.

No assertion on times (speed is what the benchmark reports, not what the tests check).
"""

import io
import json
import math
import os

import numpy as np
import pytest

pytest.importorskip("osqp")
pytest.importorskip("clarabel")

import tinympc  # noqa: E402
from tinympc import bench  # noqa: E402
from tinympc.bench import common, native, problems, report  # noqa: E402


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    options = bench.parse_args(["--quick", "--out", str(out), "--steps", "15"])
    stream = io.StringIO()
    rows = bench.run(options, report.Progress(stream=stream))
    files = bench.write_outputs(rows, options)
    return options, rows, files, stream.getvalue()


def test_quick_benchmark_end_to_end(quick_run):
    options, rows, files, progress = quick_run
    quick = problems.benchmark_problems(quick=True, steps=25)
    assert len(rows) == 2 * len(quick)
    assert {r["family"] for r in rows} == {"n", "m", "N", "quadrotor"}
    for r in rows:
        assert set(r) == set(common.ROW_KEYS)
        assert r["solver"] in ("tinympc", "osqp")
        assert r["steps"] == 15
        for key in ("time_median", "time_p99", "time_max", "own_time_median", "time_per_iter"):
            assert math.isfinite(r[key]) and r[key] > 0, key
        assert r["time_median"] <= r["time_p99"] <= r["time_max"]
        assert 1 <= r["iter_median"] <= r["iter_max"]
        assert 0 <= r["max_iter_hits"] <= r["unsolved"] <= r["steps"]
        assert 0 <= r["u0_err_median"] <= r["u0_err_max"] < 1.0
        assert r["reference"] == "clarabel"
        assert len(r["step_times"]) == len(r["step_iters"]) == 15
        assert max(r["step_times"]) == pytest.approx(r["time_max"], abs=1e-9)
        assert max(r["step_iters"]) == r["iter_max"]
    engines = {r["engine"] for r in rows if r["solver"] == "tinympc"}
    assert engines <= {"numpy_engine", "c_engine"} and len(engines) == 1
    # the engine that ran is shown in the progress display
    assert f"tinympc.engine.{engines.pop()}" in progress
    assert "[native] 5 problems" in progress


def test_quick_benchmark_table_and_files(quick_run):
    options, rows, files, _ = quick_run
    text = open(files["table"]).read()
    header = next(line for line in text.splitlines() if line.startswith("| path"))
    assert [c.strip() for c in header.strip("|").split("|")] == list(report.TABLE_COLUMNS)
    body = [line for line in text.splitlines() if line.startswith("| native")]
    assert len(body) == len(rows)
    for line in body:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert len(cells) == len(report.TABLE_COLUMNS)
        for c in cells[6:10]:                       # times in us
            assert math.isfinite(float(c)) and float(c) > 0
        if cells[5] == "tinympc":                   # the ratio is on the TinyMPC line
            assert float(cells[-1]) > 0
        else:
            assert cells[-1] == ""
    assert "CPU:" in text and "TinyMPC engine:" in text
    data = json.load(open(files["json"]))
    assert len(data["rows"]) == len(rows) and "cpu" in data["machine"]
    for key in ("sweeps", "per_iteration", "quadrotor"):
        with open(files[key], "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_ratio_pairs_solvers_of_the_same_problem():
    rows = [dict(path="native", problem="p", solver="tinympc", time_median=2e-6),
            dict(path="native", problem="p", solver="osqp", time_median=8e-6),
            dict(path="native", problem="q", solver="osqp", time_median=1e-6)]
    assert report.ratios(rows) == {("native", "p"): 0.25}


def test_random_problems_are_marginally_stable_controllable_and_seeded():
    a = problems.random_problem(8, 3, 10, steps=30, seed=5)
    b = problems.random_problem(8, 3, 10, steps=30, seed=5)
    A, B = a.data["A"], a.data["B"]
    np.testing.assert_array_equal(A, b.data["A"])
    np.testing.assert_array_equal(a.disturbances, b.disturbances)
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(A)), 1.0, atol=1e-12)
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(8)])
    assert np.linalg.matrix_rank(ctrb) == 8
    # the kicks at steps 0, 25 saturate the LQR input 3x
    K = problems.lqr_gain(A, B, a.data["Q"], a.data["R"])
    noise = a.disturbances[1]
    assert np.max(np.abs(K @ (a.disturbances[0] - noise))) == pytest.approx(3.0, rel=0.05)


def test_sweeps_have_the_papers_dimensions():
    full = problems.benchmark_problems(steps=2)
    sweep = {f: [(bp.n, bp.m, bp.N) for bp in full if bp.family == f] for f in ("n", "m", "N")}
    assert sweep["n"] == [(n, 4, 10) for n in range(4, 33, 4)]
    assert sweep["m"] == [(10, m, 10) for m in range(4, 33, 4)]
    assert [d[2] for d in sweep["N"]][0] == 4 and sweep["N"][-1] == (10, 4, 50)
    quad = [bp for bp in full if bp.family == "quadrotor"]
    assert len(quad) == 1 and (quad[0].n, quad[0].m, quad[0].N) == (12, 4, 20)


def test_reference_trajectory_and_independent_references():
    bp = problems.random_problem(6, 3, 8, steps=20, seed=3, family="n", sweep_value=6)
    traj = common.trajectory(bp, "clarabel")
    # the closed loop follows the model with the reference input applied
    A, B = bp.data["A"], bp.data["B"]
    for t in range(bp.steps - 1):
        np.testing.assert_allclose(traj.x0[t + 1], A @ traj.x0[t] + B @ traj.u0_ref[t]
                                   + bp.disturbances[t + 1], atol=1e-12)
    assert np.all(np.abs(traj.u0_ref) <= 1 + 1e-8)
    assert 0.1 <= traj.active_share <= 1.0          # the box is active under the kicks
    # Clarabel and OSQP at 1e-9 agree on the first input (two independent references)
    qp = tinympc.to_qp(bp.make_problem(), traj.x0[0])
    other = common.make_reference(qp, "osqp")
    for t in range(0, bp.steps, 5):
        _, u = qp.split(other.solve(traj.x0[t]))
        np.testing.assert_allclose(u[0], traj.u0_ref[t], atol=1e-6)


def test_u0_error_is_measured_against_the_reference():
    bp = problems.random_problem(4, 2, 6, steps=10, seed=1, family="n", sweep_value=4)
    traj = common.trajectory(bp)
    ones = np.ones(bp.steps)
    exact = common.summarize("native", bp, traj, "tinympc", "x", ones, ones, ones,
                             ["solved"] * bp.steps, traj.u0_ref, "max_iter_reached")
    assert exact["u0_err_max"] == 0.0
    shifted = traj.u0_ref.copy()
    shifted[3, 1] += 0.25
    row = common.summarize("native", bp, traj, "osqp", "x", ones, ones, ones,
                           ["solved"] * 9 + ["maximum iterations reached"], shifted,
                           "maximum iterations reached")
    assert row["u0_err_max"] == pytest.approx(0.25) and row["u0_err_median"] == 0.0
    assert row["max_iter_hits"] == 1 and row["unsolved"] == 1


def test_tight_tolerance_gives_small_u0_error(tmp_path):
    options = bench.parse_args(["--families", "n", "--steps", "15", "--eps", "1e-7",
                                "--max-iter", "20000", "--out", str(tmp_path)])
    bp = problems.random_problem(4, 4, 10, steps=15, seed=7, family="n", sweep_value=4)
    traj = common.trajectory(bp)
    row_t = native.run_tinympc(bp, traj, options)
    row_o = native.run_osqp(bp, traj, options)
    assert row_t["unsolved"] == 0 and row_o["unsolved"] == 0
    assert row_t["u0_err_max"] < 1e-4
    assert row_o["u0_err_max"] < 1e-4
    # at the benchmark's tolerance: polished (the default) exact, unpolished larger
    row_l = native.run_tinympc(bp, traj, bench.parse_args(["--out", str(tmp_path)]))
    assert row_l["u0_err_max"] < 1e-8
    row_u = native.run_tinympc(bp, traj, bench.parse_args(["--out", str(tmp_path),
                                                           "--no-polish"]))
    assert row_u["u0_err_max"] > max(1e-6, row_t["u0_err_max"])


def test_missing_path_is_skipped_with_a_message(tmp_path):
    module, reason = bench.load_path("no_such_path")
    assert module is None and "tinympc.bench.no_such_path_path is not available" in reason
    assert bench.load_path("native")[0] is native
    options = bench.parse_args(["--quick", "--families", "N", "--steps", "5",
                                "--out", str(tmp_path)])
    options.paths = ("no_such_path", "native")
    stream = io.StringIO()
    rows = bench.run(options, report.Progress(stream=stream))
    assert "[no_such_path] skipped" in stream.getvalue()
    assert {r["path"] for r in rows} == {"native"} and len(rows) == 2


def test_bad_options_are_rejected(capsys):
    with pytest.raises(SystemExit):
        bench.parse_args(["--path", "matlab"])
    assert "unknown path" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.parse_args(["--families", "n,k"])
    assert "unknown family" in capsys.readouterr().err


def test_command_line_quick(tmp_path, capsys):
    from tinympc.__main__ import main
    rc = main(["bench", "--quick", "--families", "quadrotor", "--steps", "8", "--quiet",
               "--no-plots", "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "| native | quadrotor | 12 | 4 | 20 | tinympc |" in out
    assert os.path.exists(tmp_path / "results.md")


def test_results_go_between_the_doc_markers(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Title\n\nintro\n\n{report.DOC_BEGIN}\nold results\n"
                   f"{report.DOC_END}\n\nend\n")
    png = tmp_path / "out" / "sweeps.png"
    png.parent.mkdir()
    png.write_bytes(b"")
    report.update_doc(str(doc), "# Run\n\n| a |\n\n## Targets\n", {"sweeps": str(png)})
    text = doc.read_text()
    assert text.startswith("# Title\n\nintro\n\n" + report.DOC_BEGIN)
    assert "old results" not in text and text.endswith(report.DOC_END + "\n\nend\n")
    assert "## Run" in text and "### Targets" in text and "![sweeps](out/sweeps.png)" in text


def test_update_doc_replaces_each_of_several_blocks(tmp_path):
    doc = tmp_path / "e.md"
    a = ("<!-- experiments a begin -->", "<!-- experiments a end -->")
    b = ("<!-- experiments b begin -->", "<!-- experiments b end -->")
    doc.write_text(f"# T\n\n{a[0]}\nold a\n{a[1]}\n\nprose\n\n{b[0]}\nold b\n{b[1]}\n\nend\n")
    png = tmp_path / "img" / "p.png"
    png.parent.mkdir()
    png.write_bytes(b"")
    report.update_doc(str(doc), "new a", {"plot": str(png)}, begin=a[0], end=a[1])
    report.update_doc(str(doc), "new b", {}, begin=b[0], end=b[1])
    text = doc.read_text()
    assert "old" not in text and "prose" in text and text.endswith("end\n")
    assert f"{a[0]}\n\nnew a\n\n![plot](img/p.png)\n\n{a[1]}" in text
    assert f"{b[0]}\n\nnew b\n\n{b[1]}" in text
    # the default markers are still bench's
    report.update_doc(str(doc), "bench", {})
    assert doc.read_text().count(report.DOC_BEGIN) == 1


def test_path_with_a_missing_dependency_is_skipped(monkeypatch):
    def fake_import(name):
        if name == "tinympc.bench.cvxpy":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        raise ModuleNotFoundError("No module named 'cvxpy'", name="cvxpy")

    monkeypatch.setattr(bench.importlib, "import_module", fake_import)
    module, reason = bench.load_path("cvxpy")
    assert module is None and reason == ("module tinympc.bench.cvxpy_path needs cvxpy, "
                                         "which is not installed")


def test_broken_and_off_schema_paths_are_reported_and_left_out(monkeypatch, tmp_path):
    class Broken:
        @staticmethod
        def run(options, progress):
            progress("working")                  # a path may call the display with text
            raise RuntimeError("boom")

    class OffSchema:
        @staticmethod
        def run(options, progress):
            return [dict(path="off", problem="p", solver="tinympc", median_ms=1.0)]

    fakes = {"broken": Broken, "off": OffSchema}
    real = bench.load_path
    monkeypatch.setattr(bench, "load_path",
                        lambda name: (fakes[name], None) if name in fakes else real(name))
    options = bench.parse_args(["--quick", "--families", "N", "--steps", "4", "--no-plots",
                                "--out", str(tmp_path)])
    options.paths = ("broken", "off", "native")
    stream = io.StringIO()
    rows = bench.run(options, report.Progress(stream=stream))
    text = stream.getvalue()
    assert "[broken] failed: RuntimeError: boom" in text
    assert "[off] left out: 1 of 1 rows lack the row schema's keys" in text
    assert {r["path"] for r in rows} == {"native"}
    assert options.path_status["native"] == "ran: 2 rows"
    files = bench.write_outputs(rows, options)
    assert "broken failed: RuntimeError: boom" in open(files["table"]).read()
    assert json.load(open(files["json"]))["other_rows"][0]["median_ms"] == 1.0


def test_time_model_fit_recovers_cost_per_iteration_and_per_call():
    iters = np.array([2, 3, 3, 5, 8, 13, 40, 2, 4, 100])
    times = 50e-6 + 2e-6 * iters
    times[3] += 5e-3                      # one preempted step
    per_iter, per_call = common.fit_time_model(times, iters)
    assert per_iter == pytest.approx(2e-6, rel=1e-9)
    assert per_call == pytest.approx(50e-6, rel=1e-9)
    assert all(math.isnan(v) for v in common.fit_time_model([1e-5, 2e-5], [4, 4]))
