"""The MCU benchmark's driver: rows with sizes and instruction counts for tinympc and OSQP."""

from types import SimpleNamespace

import numpy as np
import pytest

from tinympc.bench import mcu as bench
from tinympc.codegen import core_sources, mcu


def test_the_mcu_benchmark_draws_the_host_benchmarks_problems():
    from tinympc.bench import problems

    host = {bp.name: bp for bp in problems.benchmark_problems(quick=True, steps=12)}
    mcu_set = bench.benchmark_problems(quick=True, steps=12)
    assert [label for label, _, _ in mcu_set][:6] == [
        "quadrotor", "quadrotor max_iter=3", "quadrotor scaling=cost",
        "quadrotor keep_factorization=False", "quadrotor polish=False",
        "quadrotor scaling=cost polish=False"]
    assert [extra for _, _, extra in mcu_set][:6] == [
        {}, bench.CAPPED_SETTINGS, {"scaling": "cost"}, {"keep_factorization": False},
        {"polish": False}, {"scaling": "cost", "polish": False}]
    assert all(mcu_set[i][1] is mcu_set[0][1] for i in range(6))   # the same closed loop
    sweeps = [(label, bp) for label, bp, _ in mcu_set[6:]]
    assert [label for label, _ in sweeps] == [n for n in host if n != "quadrotor"]
    for label, bp in sweeps:
        for key in ("A", "B", "Q", "R", "u_min", "u_max"):
            np.testing.assert_array_equal(bp.data[key], host[label].data[key])
        np.testing.assert_array_equal(bp.disturbances, host[label].disturbances)
    quad = mcu_set[0][1]
    assert (quad.n, quad.m, quad.N) == (12, 4, bench.QUADROTOR_N)
    np.testing.assert_allclose(quad.data["A"], bench.quadrotor_problem().A)


def test_closed_loop_applies_the_disturbances_as_the_host_benchmark():
    from tinympc.bench import problems

    bp = problems.random_problem(4, 2, 10, steps=25, seed=3)
    x1, kick = bench.closed_loop(bp)
    np.testing.assert_array_equal(x1, bp.x_init + bp.disturbances[0])
    np.testing.assert_array_equal(kick[:-1], bp.disturbances[1:])
    assert kick.shape == (25, 4) and not np.any(kick[-1])


def test_run_small_problem_with_osqp(tmp_path, monkeypatch):
    if not any(p.endswith(".c") for p in core_sources()):
        pytest.skip("the C core sources (tinympc/csrc/*.c) are not in this checkout")
    msg = mcu.missing_tools_message("cm4", "qemu")
    if msg:
        pytest.skip(msg)
    pytest.importorskip("osqp")
    options = SimpleNamespace(quick=True, families=("n",), steps=12, osqp=True, quiet=True,
                              workdir=str(tmp_path))
    from tinympc.bench import problems
    monkeypatch.setattr(problems, "QUICK_SWEEPS", {"n": dict(values=(4,), m=4, N=10)})
    rows = bench.run(options)
    assert [(r["problem"], r["solver"]) for r in rows] == [("n=4", "tinympc"), ("n=4", "osqp")]
    for r in rows:
        assert "error" not in r, r
        assert r["n"] == 4 and r["m"] == 4 and r["N"] == 10 and r["steps"] == 12
        assert 0 < r["ram_solver"] < r["ram"] and 0 < r["flash_solver"] < r["flash"]
        assert r["insns_max"] >= r["insns_median"] > 0
        assert r["insns_max"] % mcu.INSNS_PER_TICK == 0
        assert r["iter_max"] >= 1 and r["unsolved"] == 0 or r["solver"] == "osqp"
        if r["solver"] == "tinympc":
            # float32 generated code polishes by default: every step a verified polish, its
            # first input the float64 optimum of the step's QP to float32's rounding
            assert r["polished"] == r["steps"]
            assert 0 < r["u0_err"] < 1e-5
        else:
            assert 0 < r["u0_err"] < 5e-2    # OSQP at eps 1e-3
    table = bench.format_table(rows)
    assert "| n=4 | tinympc |" in table and "| n=4 | osqp" in table
    tiny, osqp_row = rows
    assert tiny["ram"] < osqp_row["ram"]          # the cached solver needs far less RAM


def test_doc_gets_the_table_between_its_markers(tmp_path, monkeypatch):
    doc = tmp_path / "doc.md"
    doc.write_text(f"intro\n\n{bench.DOC_BEGIN}\nold table\n{bench.DOC_END}\n\noutro\n")
    rows = [dict(problem="n=4", solver="tinympc", n=4, m=4, N=10, ram=4000, data=100, bss=3000,
                 stack=900, flash=30000, ram_solver=3000, flash_solver=25000,
                 insns_median=100000, insns_max=300000, insns_max_warm=200000, iter_median=2,
                 iter_max=9, unsolved=0, steps=12)]
    monkeypatch.setattr(bench, "run", lambda options: rows)
    assert bench.main(["--no-osqp", "--out", str(tmp_path / "out"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("intro\n") and text.rstrip().endswith("outro")
    assert "old table" not in text and text.count(bench.DOC_BEGIN) == 1
    block = text.split(bench.DOC_BEGIN)[1].split(bench.DOC_END)[0]
    assert "| n=4 | tinympc |" in block and "1 problems, 12-step closed loops" in block
    assert (tmp_path / "out" / "mcu.md").read_text().strip() in block


def test_generated_float32_code_answers_the_saturating_quadrotor_by_warm_steps(tmp_path):
    """The MCU benchmark's quadrotor (500 Hz, N = 15) kicked into its motor limits, in the
    generated single-precision code on the emulated Cortex-M4: after the cold first step,
    steps 2-14 are answered by the warm step's polish with no ADMM iteration. Its guess is
    the previous polished solution shifted (the iterate after a verified polish, in float32
    too), taken also while one motor's limit is held to the horizon's end, and repaired once
    where the plan releases a limit. Every step verified, u_0 the float64 optimum of the
    step's QP to float32's rounding, inside the motor box."""
    if not any(p.endswith(".c") for p in core_sources()):
        pytest.skip("the C core sources (tinympc/csrc/*.c) are not in this checkout")
    msg = mcu.missing_tools_message("cm4", "qemu")
    if msg:
        pytest.skip(msg)
    _, bp, _ = bench.benchmark_problems(families=("quadrotor",), steps=15)[0]
    problem = bp.make_problem()
    x1, kick = bench.closed_loop(bp)
    res = bench.measure_tinympc(problem, x1, kick, str(tmp_path),
                                dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=500))
    assert res["polished"] == [1] * 15
    assert res["iterations"][0] > 0                     # the kick: ADMM finds the set
    assert res["iterations"][1:14] == [0] * 13, res["iterations"]
    assert bench.u0_error(problem, res) < 1e-5
    lo, hi = (b[0].astype(np.float32) for b in (problem.u_sets.lower, problem.u_sets.upper))
    assert np.all(res["u"] >= lo) and np.all(res["u"] <= hi)
