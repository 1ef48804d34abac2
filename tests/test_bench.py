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


def _solvers_here():
    """The native path's solvers with this environment's packages (the test extras install
    daqp and piqp; proxsuite is optional)."""
    return ["tinympc", "osqp", "osqp-polished"] + [
        name for name, package in native.OPTIONAL_PEERS.items() if _installed(package)]


def _installed(package):
    try:
        __import__(package)
        return True
    except ImportError:
        return False


def test_quick_benchmark_end_to_end(quick_run):
    options, rows, files, progress = quick_run
    quick = problems.benchmark_problems(quick=True, steps=25)
    solvers = _solvers_here()
    assert len(rows) == len(solvers) * len(quick)
    assert [r["solver"] for r in rows[:len(solvers)]] == solvers
    assert {r["family"] for r in rows} == {"n", "m", "N", "quadrotor"}
    for r in rows:
        assert set(r) == set(common.ROW_KEYS)
        assert r["steps"] == 15
        for key in ("time_median", "time_p99", "time_max", "time_per_iter"):
            assert math.isfinite(r[key]) and r[key] > 0, key
        # PIQP and ProxQP report no solve time unless asked to (compute_timings)
        assert math.isfinite(r["own_time_median"]) == (r["solver"] not in ("piqp", "proxqp"))
        assert r["time_median"] <= r["time_p99"] <= r["time_max"]
        assert 1 <= r["iter_max"] and r["iter_median"] <= r["iter_max"]
        assert 0 <= r["max_iter_hits"] <= r["unsolved"] <= r["steps"]
        assert 0 <= r["u0_err_median"] <= r["u0_err_p99"] <= r["u0_err_max"] < 1.0
        assert r["reference"] == "clarabel"
        assert len(r["step_times"]) == len(r["step_iters"]) == 15
        assert max(r["step_times"]) == pytest.approx(r["time_max"], abs=1e-9)
        assert max(r["step_iters"]) == r["iter_max"]
    engines = {r["engine"] for r in rows if r["solver"] == "tinympc"}
    assert engines <= {"numpy_engine", "c_engine"} and len(engines) == 1
    # the engine that ran is shown in the progress display
    assert f"tinympc.engine.{engines.pop()}" in progress
    assert "[native] 5 problems" in progress


def test_peers_answer_to_their_tolerance(quick_run):
    """DAQP is exact; PIQP at eps 1e-3 (an interior point) is far inside it; OSQP's polish
    brings its median error from eps level to round-off; nobody reports failures."""
    pytest.importorskip("daqp")
    pytest.importorskip("piqp")
    _, rows, _, _ = quick_run
    by = {}
    for r in rows:
        by.setdefault(r["problem"], {})[r["solver"]] = r
    for problem, row in by.items():
        assert row["daqp"]["unsolved"] == 0 and row["daqp"]["u0_err_max"] < 1e-7, problem
        assert row["piqp"]["unsolved"] == 0 and row["piqp"]["u0_err_max"] < 1e-3, problem
        assert row["tinympc"]["unsolved"] == 0 and row["tinympc"]["u0_err_p99"] < 1e-7
        assert row["osqp-polished"]["u0_err_median"] < 1e-8, problem
        assert row["osqp"]["u0_err_median"] > 10 * row["osqp-polished"]["u0_err_median"]
        if "proxqp" in row:
            assert row["proxqp"]["unsolved"] == 0 and row["proxqp"]["u0_err_max"] < 0.1


def _constrained_bench_problem(steps=12):
    """A BenchProblem with state boxes, state and input halfspaces; the halfspace binds."""
    import sys
    sys.path.insert(0, os.path.dirname(__file__))
    from problems import random_psd, random_system   # the tests' helpers
    rng = np.random.default_rng(4)
    n, m, N = 5, 2, 8
    A, B = random_system(rng, n, m)
    G = rng.standard_normal((2, n))
    G /= np.linalg.norm(G, axis=1, keepdims=True)
    data = dict(A=A, B=B, Q=10 * random_psd(rng, n), R=random_psd(rng, m), N=N,
                Qf=5 * random_psd(rng, n), x_min=np.full(n, -1.2), x_max=np.full(n, 1.2),
                x_halfspaces=(G, np.full(2, 0.5)), u_min=-3.0, u_max=3.0,
                u_halfspaces=(np.array([[1.0, 1.0]]), np.array([4.0])),
                x_ref=np.tile(1.5 * G[0], (N, 1)), f=0.01 * rng.standard_normal(n))
    return problems.BenchProblem("constrained", "n", n, data, np.zeros(n),
                                 np.zeros((steps, n)), 0), G


def test_condensed_qp_is_the_stated_qp():
    bp, G = _constrained_bench_problem()
    problem = bp.make_problem()
    x0 = np.array([0.2, -0.1, 0.3, 0.0, 0.1])
    qp = tinympc.to_qp(problem, x0)
    d = native.condense(qp, bp.n)
    rng = np.random.default_rng(0)
    u = rng.standard_normal(len(d["lb"]))
    # v = M u + S x0 + c, recovered by simulating the dynamics with these inputs
    x = [x0]
    for k in range(bp.N - 1):
        x.append(problem.A @ x[-1] + problem.B @ u[k * bp.m:(k + 1) * bp.m] + problem.f)
    v = np.zeros(qp.P.shape[0])
    v[qp.x_index.ravel()] = np.concatenate(x)
    v[qp.u_index.ravel()] = u
    np.testing.assert_allclose(qp.A @ v, qp.b, atol=1e-12)
    # same cost up to a constant: compare differences between two input sequences
    w = v.copy()
    u2 = u + 0.1 * rng.standard_normal(len(u))

    def full_cost(vec):
        return 0.5 * vec @ (qp.P @ vec) + qp.q @ vec

    def condensed_cost(uu):
        return 0.5 * uu @ d["H"] @ uu + (d["F"] @ x0 + d["f0"]) @ uu

    x = [x0]
    for k in range(bp.N - 1):
        x.append(problem.A @ x[-1] + problem.B @ u2[k * bp.m:(k + 1) * bp.m] + problem.f)
    w[qp.x_index.ravel()] = np.concatenate(x)
    w[qp.u_index.ravel()] = u2
    assert condensed_cost(u2) - condensed_cost(u) == pytest.approx(
        full_cost(w) - full_cost(v), rel=1e-10)
    # general rows: the boxes of x_2..x_N, their halfspaces, the inputs' halfspaces (the
    # rows on x_1 alone are left out); hi0 - D x0 - Ag u is each row's slack at v
    xs = v[qp.x_index[1:]]
    slack = np.concatenate([(1.2 - xs).ravel(), (0.5 - xs @ G.T).ravel(), 4.0 - _stage_sums(u, 2)])
    np.testing.assert_allclose(d["hi0"] - d["D"] @ x0 - d["Ag"] @ u, slack, atol=1e-12)
    np.testing.assert_allclose(d["Ag"][:xs.size] @ u + d["D"][:xs.size] @ x0
                               - d["lo0"][:xs.size], (xs + 1.2).ravel(), atol=1e-12)
    assert np.all(d["lb"] == -3.0) and np.all(d["ub"] == 3.0)


def _stage_sums(u, m):
    return u.reshape(-1, m).sum(axis=1)


def test_peers_on_state_constraints_match_the_reference():
    """DAQP's per-step bound updates (general rows), PIQP's and ProxQP's halfspace rows."""
    pytest.importorskip("daqp")
    pytest.importorskip("piqp")
    bp, G = _constrained_bench_problem()
    traj = common.trajectory(bp)
    qp = tinympc.to_qp(bp.make_problem(), traj.x0[0])
    x, _ = qp.split(common.make_reference(qp).solve(traj.x0[0]))
    assert np.min(0.5 - x[1:] @ G.T) < 1e-8            # a state halfspace is active
    options = bench.parse_args(["--eps", "1e-6", "--steps", str(bp.steps)])
    row = native.run_daqp(bp, traj, options)
    assert row["unsolved"] == 0 and row["u0_err_max"] < 1e-7
    row = native.run_piqp(bp, traj, options)
    assert row["unsolved"] == 0 and row["u0_err_max"] < 1e-5
    if _installed("proxsuite"):
        row = native.run_proxqp(bp, traj, options)
        assert row["unsolved"] == 0 and row["u0_err_max"] < 1e-4


def test_missing_optional_peer_is_skipped_with_a_note(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "OPTIONAL_PEERS",
                        {"daqp": "daqp", "piqp": "no_such_package_for_the_bench"})
    options = bench.parse_args(["--quick", "--families", "N", "--steps", "4", "--no-plots",
                                "--out", str(tmp_path)])
    stream = io.StringIO()
    rows = bench.run(options, report.Progress(stream=stream))
    assert [r["solver"] for r in rows] == ["tinympc", "osqp", "osqp-polished"] + (
        ["daqp"] if _installed("daqp") else [])
    note = "piqp skipped: package no_such_package_for_the_bench is not installed"
    assert f"[native] {note}" in stream.getvalue()
    files = bench.write_outputs(rows, options)
    assert f"Notes: {note}" in open(files["table"]).read()


def test_quick_benchmark_table_and_files(quick_run):
    options, rows, files, _ = quick_run
    text = open(files["table"]).read()
    header = next(line for line in text.splitlines() if line.startswith("| path"))
    assert [c.strip() for c in header.strip("|").split("|")] == list(report.TABLE_COLUMNS)
    body = [line for line in text.splitlines() if line.startswith("| native")]
    assert len(body) == len(rows)
    col = {c: i for i, c in enumerate(report.TABLE_COLUMNS)}
    for line, r in zip(body, rows):
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert len(cells) == len(report.TABLE_COLUMNS)
        assert cells[col["solver"]] == r["solver"] and cells[col["problem"]] == r["problem"]
        for c in ("median [us]", "p99 [us]", "max [us]"):
            assert float(cells[col[c]]) == pytest.approx(
                r[{"median [us]": "time_median", "p99 [us]": "time_p99",
                   "max [us]": "time_max"}[c]] * 1e6, abs=0.051)
        for c, key in (("u0 err p99", "u0_err_p99"), ("u0 err max", "u0_err_max")):
            assert float(cells[col[c]]) == pytest.approx(r[key], rel=0.051)
        assert int(cells[col["not solved"]]) == r["unsolved"]
        med, p99 = cells[col["TinyMPC/solver med"]], cells[col["TinyMPC/solver p99"]]
        if r["solver"] in ("tinympc", "osqp-polished"):
            assert med == p99 == ""
        else:                                           # on each peer's line
            t = next(x for x in rows if x["problem"] == r["problem"]
                     and x["solver"] == "tinympc")
            assert float(med) == float(f"{t['time_median'] / r['time_median']:.3g}")
            assert float(p99) == float(f"{t['time_p99'] / r['time_p99']:.3g}")
    assert "CPU:" in text and "TinyMPC engine:" in text
    data = json.load(open(files["json"]))
    assert len(data["rows"]) == len(rows) and "cpu" in data["machine"]
    seconds = data["machine"]["import_time"]
    assert 0.0 < seconds < 30.0
    assert f"- `import tinympc`: {seconds:.3f} s (the fastest of 5 fresh interpreters" in text
    for key in ("sweeps", "per_iteration", "quadrotor", "accuracy"):
        with open(files[key], "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_import_time_line_says_whether_the_target_is_met():
    info = dict(common.machine_info(), import_time=0.25)
    assert "- `import tinympc`: 0.250 s (the fastest of 5 fresh interpreters; target <= 0.3 s: " \
           "met)" in report.machine_markdown(info, {"c_engine"})
    info["import_time"] = 0.31
    assert "target <= 0.3 s: **missed**)" in report.machine_markdown(info, {"c_engine"})
    info["import_time"] = None
    assert "import tinympc" not in report.machine_markdown(info, {"c_engine"})


def test_ratio_pairs_solvers_of_the_same_problem():
    rows = [dict(path="native", problem="p", solver="tinympc", time_median=2e-6, time_p99=6e-6),
            dict(path="native", problem="p", solver="osqp", time_median=8e-6, time_p99=4e-6),
            dict(path="native", problem="p", solver="daqp", time_median=1e-6, time_p99=3e-6),
            dict(path="native", problem="p", solver="osqp-polished", time_median=9e-6,
                 time_p99=9e-6),
            dict(path="native", problem="q", solver="osqp", time_median=1e-6, time_p99=1e-6)]
    assert report.ratios(rows) == {("native", "p"): 0.25}
    assert report.peer_ratios(rows) == {("native", "p", "osqp"): (0.25, 1.5),
                                        ("native", "p", "daqp"): (2.0, 2.0)}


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
    assert row["u0_err_p99"] == pytest.approx(np.percentile([0.0] * 9 + [0.25], 99))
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
    assert {r["path"] for r in rows} == {"native"} and len(rows) == len(_solvers_here())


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
    assert options.path_status["native"] == f"ran: {len(_solvers_here())} rows"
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


def _row(problem, family, solver, median, p99, err_p99=0.0, unsolved=0):
    return dict(path="native", problem=problem, family=family, solver=solver, steps=10,
                time_median=median, time_p99=p99, u0_err_p99=err_p99, unsolved=unsolved)


def test_issue10_targets_are_checked_per_family():
    rows = [_row("quadrotor", "quadrotor", "tinympc", 2e-6, 5e-6, err_p99=3e-9),
            _row("quadrotor", "quadrotor", "daqp", 10e-6, 6e-6),
            _row("quadrotor", "quadrotor", "osqp", 50e-6, 90e-6),
            _row("n=4", "n", "tinympc", 2e-6, 5e-6, err_p99=2e-7),
            _row("n=4", "n", "daqp", 4e-6, 4e-6),
            _row("n=8", "n", "tinympc", 1e-6, 2e-6, unsolved=1),
            _row("n=8", "n", "daqp", 10e-6, 10e-6),
            _row("N=6", "N", "tinympc", 1e-6, 2e-6)]
    lines = report.targets_issue10_markdown(rows).splitlines()
    quad = [s for s in lines if s.startswith("- quadrotor")]
    assert quad[0].startswith("- quadrotor: TinyMPC u0 error p99 = 3.0e-09") and \
        quad[0].endswith(": met")
    assert "TinyMPC/DAQP median = 0.2 " in quad[1] and "p99 = 0.833 " in quad[1] \
        and quad[1].endswith(": met")
    assert "= 25.00x" in quad[2] and quad[2].endswith(": met")
    n = [s for s in lines if s.startswith("- n sweep")]
    # the worst problem of the family is shown: n=4's error, n=8's unsolved step
    assert "p99 = 2.0e-07 (worst: n=4" in n[0] and "not solved = 1 of 20" in n[0] \
        and n[0].endswith("**missed**")
    assert "median = 0.5 (worst: n=4" in n[1] and "p99 = 1.25 (worst: n=4" in n[1] \
        and n[1].endswith("**missed**")
    assert "- N sweep: DAQP not in this run (TinyMPC/DAQP not checked)" in lines
    assert not any("m sweep" in s for s in lines)
    assert "no-polish" in report.targets_issue10_markdown(rows, polished=False)
    assert report.targets_issue10_markdown([]) == ""


def test_accuracy_plot_has_a_panel_per_family(tmp_path):
    rows = [_row("quadrotor", "quadrotor", "tinympc", 2e-6, 5e-6, err_p99=0.0),
            _row("n=4", "n", "daqp", 4e-6, 4e-6, err_p99=1e-9)]
    for r in rows:
        r["engine"] = "c_engine"
    f = report.plot_accuracy(rows, str(tmp_path / "a.png"))
    import matplotlib.image
    assert matplotlib.image.imread(f).shape[1] == pytest.approx(2 * 4.6 * 120, abs=2)
    assert report.plot_accuracy(rows, str(tmp_path / "b.png"), path="cvxpy") is None
