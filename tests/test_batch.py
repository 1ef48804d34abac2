"""solve_batch and simulate_batch: every row is what a solver of its own gives, bit for bit,
whatever the threads, chunks or Dask workers; bad input is a clear error."""

import sys
import warnings

import numpy as np
import pytest

import tinympc
from tinympc import batch as batch_module
from problems import clarabel_reference, random_problem, rel_err

FIELDS = ("x", "u", "iterations", "polished", "status", "primal_residual", "dual_residual",
          "rho", "rho_switches")


@pytest.fixture(scope="module")
def case():
    """A problem with an active input box, a state box and halfspaces, and initial states of
    which some leave the stage-1 set (primal infeasible) and many saturate the inputs."""
    rng = np.random.default_rng(15)
    prob = random_problem(rng, 4, 2, 8, halfspaces=2, refs=True, u_bound=0.3)
    X0 = 0.5 * rng.standard_normal((40, 4))
    X0[3] = [1.6, 0.0, 0.0, 0.0]          # outside x_max = 1.5 at x_1
    return prob, X0


def fresh(prob, x0, settings=None, **refs):
    return tinympc.TinyMPC(prob, settings).solve(x0, **refs)


def assert_rows_are_fresh_solves(res, prob, X0, settings=None, x_ref=None, u_ref=None):
    for i, x0 in enumerate(X0):
        refs = {}
        if x_ref is not None:
            refs["x_ref"] = x_ref[i]
        if u_ref is not None:
            refs["u_ref"] = u_ref[i]
        sol = fresh(prob, x0, settings, **refs)
        assert res.status[i] == sol.status, i
        assert np.array_equal(res.x[i], sol.x) and np.array_equal(res.u[i], sol.u), i
        assert (res.iterations[i], res.polished[i], res.rho[i], res.rho_switches[i]) == \
            (sol.iterations, sol.polished, sol.rho, sol.rho_switches), i
        assert (res.primal_residual[i], res.dual_residual[i]) == \
            (sol.primal_residual, sol.dual_residual), i
        assert res.objective[i] == sol.objective, i


def assert_same_batch(a, b):
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_rows_are_fresh_solves_bit_for_bit(case, engine):
    prob, X0 = case
    res = tinympc.solve_batch(prob, X0, tinympc.Settings(engine=engine), workers=2)
    assert res.x.shape == (40, 8, 4) and res.u.shape == (40, 7, 2) and len(res) == 40
    assert res.status[3] == "primal_infeasible" and not res.polished[3]
    assert res.solved.sum() >= 30 and res.polished.sum() >= 28
    assert np.sum(np.isclose(np.abs(res.u), 0.3)) > 20      # the input box is active
    assert np.all(np.abs(res.u) <= 0.3)
    assert_rows_are_fresh_solves(res, prob, X0, tinympc.Settings(engine=engine))


@pytest.mark.filterwarnings("ignore:Clarabel.rs terminated with status PrimalInfeasible")
def test_batch_matches_clarabel_on_active_constraints(case):
    prob, X0 = case
    res = tinympc.solve_batch(prob, X0[:8])
    assert res.status[3] == "primal_infeasible"
    for i in range(8):
        status, x, u, obj, _ = clarabel_reference(prob, X0[i])
        if res.status[i] == "primal_infeasible":   # x0 outside the x_1 set, or a certificate
            assert status == "infeasible"
            continue
        assert res.status[i] == "solved" and res.polished[i]
        assert rel_err(res.u[i], u) < 1e-6 and rel_err(res.x[i], x) < 1e-6
        assert abs(res.objective[i] - obj) <= 1e-7 * max(1.0, abs(obj))


@pytest.mark.parametrize("workers, chunk_size", [(1, None), (1, 1), (2, 7), (3, 5), (None, 40)])
def test_threads_and_chunks_do_not_change_the_results(case, workers, chunk_size):
    prob, X0 = case
    ref = tinympc.solve_batch(prob, X0, workers=1, chunk_size=13)
    res = tinympc.solve_batch(prob, X0, workers=workers, chunk_size=chunk_size)
    assert_same_batch(res, ref)
    expected_chunks = -(-40 // chunk_size) if chunk_size else len(res.chunk_times)
    assert len(res.chunk_times) == expected_chunks


def test_max_iter_and_unpolished_statuses_match_the_solver(case):
    prob, X0 = case
    st = tinympc.Settings(max_iter=4, polishing=False)
    res = tinympc.solve_batch(prob, X0[:10], st, workers=2, chunk_size=3)
    assert "max_iter_reached" in set(res.status) and not res.polished.any()
    assert_rows_are_fresh_solves(res, prob, X0[:10], st)


def test_per_state_references(case, engine):
    prob, X0 = case
    rng = np.random.default_rng(1)
    K = 12
    x_ref = 0.5 * rng.standard_normal((K, prob.N, prob.n))
    u_ref = 0.2 * rng.standard_normal((K, prob.m))       # one value at every stage
    st = tinympc.Settings(engine=engine)
    res = tinympc.solve_batch(prob, X0[:K], st, workers=2, chunk_size=5, x_ref=x_ref,
                              u_ref=u_ref)
    assert_rows_are_fresh_solves(res, prob, X0[:K], st, x_ref=x_ref, u_ref=u_ref)
    plain = tinympc.solve_batch(prob, X0[:K])
    assert not np.array_equal(plain.u, res.u)     # the references do change the solutions


def test_missing_core_warns_once_and_loops_in_python(case, monkeypatch):
    import tinympc.solver as solver_module
    prob, X0 = case
    monkeypatch.setitem(sys.modules, "tinympc._core", None)      # import raises ImportError
    monkeypatch.delattr(tinympc, "_core", raising=False)
    monkeypatch.setattr(solver_module, "_WARNED_NO_CORE", [True])
    monkeypatch.setattr(batch_module, "_WARNED_NO_CORE", [])
    with pytest.warns(RuntimeWarning, match="solve_batch and simulate_batch run a Python loop"):
        res = tinympc.solve_batch(prob, X0[:6], workers=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = tinympc.solve_batch(prob, X0[:6], workers=2, chunk_size=4)   # no second one
    assert_same_batch(res, again)
    assert_rows_are_fresh_solves(res, prob, X0[:6], tinympc.Settings(engine="numpy"))


def test_progress_bar_with_tqdm_and_error_without_any(case, capsys, monkeypatch):
    pytest.importorskip("tqdm")
    prob, X0 = case
    tinympc.solve_batch(prob, X0, progress=True, chunk_size=10)
    assert "40/40" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "tqdm", None)
    monkeypatch.setitem(sys.modules, "rich", None)
    monkeypatch.setitem(sys.modules, "rich.progress", None)
    with pytest.raises(ImportError, match="progress=True needs tqdm or rich"):
        tinympc.solve_batch(prob, X0, progress=True)
    assert len(tinympc.solve_batch(prob, X0[:2], progress=False)) == 2


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(X0=np.zeros((5, 3))), tinympc.DataError, r"^X0: must have shape \(K, 4\)"),
    (dict(X0=np.zeros(4)), tinympc.DataError, r"^X0: must have shape \(K, 4\)"),
    (dict(X0=np.array([[0, 0, 0, 0], [0, np.nan, 0, 0]])), tinympc.DataError,
     r"^X0: row 1 contains NaN or inf"),
    (dict(x_ref=np.zeros((3, 8, 4))), tinympc.DataError,
     r"^x_ref: must have shape \(2, 8, 4\) or \(2, 4\)"),
    (dict(u_ref=np.full((2, 2), np.inf)), tinympc.DataError, r"^u_ref: contains NaN or inf"),
    (dict(X0=np.array([[1 + 5j, 0, 0, 0]])), tinympc.DataError, r"^X0: must be real"),
    (dict(x_ref=np.full((2, 4), 1j)), tinympc.DataError, r"^x_ref: must be real"),
    (dict(workers=0), tinympc.SettingsError, r"^workers: must be a positive integer"),
    (dict(chunk_size=2.5), tinympc.SettingsError, r"^chunk_size: must be a positive integer"),
    (dict(client=object(), workers=2), tinympc.SettingsError, r"^workers: with client="),
    (dict(settings=dict(rho=1)), tinympc.SettingsError, r"^settings: must be a Settings"),
    (dict(problem="mpc"), tinympc.DataError, r"^problem: must be an MPCProblem"),
])
def test_bad_input_is_a_clear_error(case, kwargs, error, match):
    prob, _ = case
    args = dict(problem=prob, X0=np.zeros((2, 4)))
    args.update(kwargs)
    with pytest.raises(error, match=match):
        tinympc.solve_batch(**args)


def test_empty_batch(case):
    prob, _ = case
    res = tinympc.solve_batch(prob, np.zeros((0, 4)))
    assert res.x.shape == (0, 8, 4) and res.status.shape == (0,) and res.objective.shape == (0,)


# ------------------------------------------------------------------- closed loops
def plant_of(prob, rng_seed=3):
    """A vectorized plant: the model plus a fixed disturbance sequence per loop."""
    A, B = prob.A, prob.B
    rng = np.random.default_rng(rng_seed)
    kicks = 0.3 * rng.standard_normal((50, prob.n))
    step = [0]

    def plant(X, U):
        out = X @ A.T + U @ B.T + kicks[step[0]]
        step[0] += 1
        return out

    return plant, kicks


@pytest.mark.parametrize("settings", [dict(), dict(shift_warm_start=False),
                                      dict(warm_start=False), dict(engine="numpy")])
def test_closed_loops_are_those_of_own_solvers(case, settings):
    prob, X0 = case
    X0 = X0[[0, 1, 2, 4, 5, 6]] * 0.8
    st = tinympc.Settings(**settings)
    steps = 6
    plant, kicks = plant_of(prob)
    sim = tinympc.simulate_batch(prob, X0, plant, steps, st, workers=2, chunk_size=4)
    assert sim.x.shape == (6, steps + 1, 4) and sim.u.shape == (6, steps, 2)
    assert np.array_equal(sim.x[:, 0], X0)
    for i in range(len(X0)):
        solver = tinympc.TinyMPC(prob, st)
        for t in range(steps):
            sol = solver.solve(sim.x[i, t])
            assert sim.status[i, t] == sol.status and sim.iterations[i, t] == sol.iterations
            assert np.array_equal(sim.u[i, t], sol.u[0]), (i, t)
            x_next = prob.A @ sim.x[i, t] + prob.B @ sol.u[0] + kicks[t]
            np.testing.assert_allclose(sim.x[i, t + 1], x_next, rtol=0, atol=1e-12)
    if st.warm_start:   # the warm starts are used: cold starts take other iterations
        cold = tinympc.simulate_batch(prob, X0, plant_of(prob)[0], steps,
                                      tinympc.Settings(warm_start=False, **settings))
        assert not np.array_equal(sim.iterations[:, 1:], cold.iterations[:, 1:])


@pytest.mark.parametrize("plant, match", [
    (lambda X, U: X[:, :2], r"^plant: returned shape \(3, 2\) at step 1, expected \(3, 4\)"),
    (lambda X, U: X * np.nan, r"^plant: returned NaN or inf at step 1 for loop 0"),
    # its imaginary part was dropped with only NumPy's ComplexWarning
    (lambda X, U: X * (1 + 0.5j), r"^plant: returned complex values at step 1"),
    ("not a function", r"^plant: must be a function"),
])
def test_bad_plant_is_a_clear_error(case, plant, match):
    prob, X0 = case
    with pytest.raises(tinympc.DataError, match=match):
        tinympc.simulate_batch(prob, X0[:3] * 0.5, plant, 2)


# ------------------------------------------------------------------- Dask
@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                       host="127.0.0.1", dashboard_address=None,
                                       silence_logs=50)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_dask_gives_the_single_process_results(case, dask_client):
    prob, X0 = case
    rng = np.random.default_rng(5)
    x_ref = 0.3 * rng.standard_normal((40, prob.N, prob.n))
    local = tinympc.solve_batch(prob, X0, workers=2, x_ref=x_ref)
    before = sum(dask_client.run(lambda: batch_module._SETUPS_BUILT[0]).values())
    res = tinympc.solve_batch(prob, X0, client=dask_client, chunk_size=3, x_ref=x_ref)
    assert_same_batch(res, local)
    assert res.workers == 2 and len(res.chunk_times) == 14
    assert res.objective[0] == local.objective[0]
    built = dask_client.run(lambda: batch_module._SETUPS_BUILT[0])
    # the setup went once to each worker: each built its solver at most once for 14 chunks
    assert sum(built.values()) - before <= 2
    assert_rows_are_fresh_solves(res, prob, X0[:5], x_ref=x_ref[:5])


# ------------------------------------------------------------------- the benchmark
def test_batch_benchmark_writes_its_table_between_the_markers(tmp_path, capsys):
    from tinympc.__main__ import main
    from tinympc.bench import batch as bench_batch
    doc = tmp_path / "batch.md"
    doc.write_text(f"# Batch\n\nbefore\n\n{bench_batch.DOC_BEGIN}\nold\n"
                   f"{bench_batch.DOC_END}\n\nafter\n")
    rc = main(["bench", "--batch", "--states", "30", "--repeat", "1", "--no-dask", "--quiet",
               "--doc", str(doc)])
    assert rc == 0
    text = doc.read_text()
    assert text.startswith("# Batch\n\nbefore\n") and text.endswith("\nafter\n")
    assert "old" not in text
    block = text.split(bench_batch.DOC_BEGIN)[1].split(bench_batch.DOC_END)[0]
    rows = [line for line in block.splitlines() if line.startswith("| near hover")
            or line.startswith("| kicked")]
    assert len(rows) == 2 and all(row.rstrip().endswith("| yes |") for row in rows)
    assert "Run: `python -m tinympc bench --batch --states 30" in block
    assert "target <= 0.5" in block and "target >= " in block
    assert "| near hover | 30 |" in capsys.readouterr().out


def test_batch_benchmark_rejects_bad_options(capsys):
    from tinympc.bench import batch as bench_batch
    for argv, match in ((["--workers", "0"], "--workers: comma-separated positive integers"),
                        (["--workers", "a"], "--workers: comma-separated positive integers"),
                        (["--states", "0"], "--states and --repeat: must be at least 1")):
        with pytest.raises(SystemExit):
            bench_batch.parse_args(argv)
        assert match in capsys.readouterr().err


# ------------------------------------------------------------------- the example
def test_policy_map_example(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).parent.parent / "examples" / "double_integrator_policy_map.py"
    spec = importlib.util.spec_from_file_location("policy_map", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    res, sim = example.main(["--grid", "21", "--out", str(tmp_path), "--save-dataset"])
    out = capsys.readouterr().out
    assert "441 states in" in out and "µs per solve" in out
    assert (tmp_path / "policy_map.png").stat().st_size > 10000
    data = np.load(tmp_path / "policy_dataset.npz")
    assert data["X0"].shape == (441, 2) and np.array_equal(data["u0"], res.u[:, 0])
    _, _, X0 = example.grid(21)
    inside = np.all(np.abs(X0) <= [example.P_MAX, example.V_MAX], axis=1)
    assert res.solved[220] and np.all(~res.solved[~inside])   # the origin; outside the box
    assert 0 < res.solved.sum() < inside.sum()               # near the walls: infeasible
    assert np.all(np.abs(res.u[res.solved]) <= example.U_MAX)
    assert np.all(sim.status == "solved")
    assert np.all(np.abs(sim.x[:, :, 0]) <= example.P_MAX + 1e-3)


def test_core_solve_batch_checks_its_buffers(case):
    pytest.importorskip("tinympc._core")
    prob, X0 = case
    setup = batch_module._setup(prob, None)
    core = setup._lane()
    K, N, n, m = 3, prob.N, prob.n, prob.m
    good = dict(X0=np.ascontiguousarray(X0[:K]), q=None, r=None, warm=None, x=np.empty((K, N, n)), u=np.empty((K, N - 1, m)),
                ints=np.zeros((K, 7), np.int32), reals=np.empty((K, 2)))

    def call(**kw):
        a = {**good, **kw}
        core.solve_batch(setup.solver._rho_home, setup._core_settings, True, True, a["X0"],
                         a["q"], a["r"], a["warm"], a["x"], a["u"], a["ints"],
                         a["reals"])
        return a

    a = call()
    assert np.all(a["ints"][:, 0] == 0) and np.all(a["ints"][:, 1] >= 1)
    assert np.array_equal(a["u"][0], tinympc.TinyMPC(prob).solve(X0[0]).u)
    readonly = np.zeros((K, 7), np.int32)
    readonly.setflags(write=False)
    for kw, match in ((dict(x=np.empty((K, N, n + 1))), r"^x: need 96 float64 numbers"),
                      (dict(u=np.empty((K, N - 1, m), np.float32)), r"^u: need 42 float64 numbers"),
                      (dict(ints=readonly), r"^ints: need a C-contiguous writable array"),
                      (dict(X0=np.zeros((K, 2 * n))[:, ::2]), r"^X0: need a C-contiguous array"),
                      (dict(X0=np.zeros((K, n + 1))), r"^X0: need 12 float64 numbers"),
                      (dict(warm=(1, 2)), rf"^warm: need a tuple of "
                                          rf"{len(batch_module.WARM_FIELDS) + 2} items")):
        with pytest.raises((ValueError, TypeError), match=match):
            call(**kw)
    with pytest.raises(TypeError, match="q and r: both arrays or both None"):
        call(q=np.zeros((K, N, n)))
    # every buffer at once (per-state linear costs and warm starts: 7 + 12 views), and the
    # warm verified sets' size checked
    warm = batch_module._Warm(setup.solver, K)
    q = np.ascontiguousarray(np.broadcast_to(setup.solver.workspace.q, (K, N, n)))
    r = np.ascontiguousarray(np.broadcast_to(setup.solver.workspace.r, (K, N - 1, m)))
    a = call(q=q, r=r, warm=warm.as_tuple())
    assert np.array_equal(a["u"][0], tinympc.TinyMPC(prob).solve(X0[0]).u)
    # a primal infeasible state's next solve starts cold (has_solution 0), as TinyMPC's does
    infeasible = a["ints"][:, 1] == 4
    assert infeasible.any() and not infeasible.all()
    assert np.array_equal(warm.state[:, 1], (~infeasible).astype(np.int32))
    assert np.all(warm.state[infeasible, 0] == setup.solver._rho_home)
    assert np.all(warm.verified[a["ints"][:, 5] == 1, -1] == 1)
    short = warm.as_tuple()[:-1] + (np.zeros((K, 3)),)
    with pytest.raises(ValueError, match="^warm verified set: need"):
        call(warm=short)


def test_warm_fields_are_the_cores_list():
    """The warm arrays batch.py keeps per state are the core's BATCH_WARM_ARRAYS, in order,
    and each is a workspace array of a consensus copy or of its multipliers."""
    core = pytest.importorskip("tinympc._core")
    assert batch_module.WARM_FIELDS == core.warm_fields()
    names = {name for name, _ in core.workspace_layout(3, 2, 4, 1, 1, True, True)}
    assert set(batch_module.WARM_FIELDS) <= names


def test_progress_falls_back_to_rich(case, monkeypatch):
    import types
    prob, X0 = case
    calls = []

    class Progress:            # rich.progress.Progress's calls used by the bar
        def start(self):
            calls.append("start")

        def add_task(self, what, total):
            calls.append(("task", what, total))
            return 7

        def advance(self, task, count):
            calls.append(("advance", task, count))

        def stop(self):
            calls.append("stop")

    rich = types.ModuleType("rich")
    rich.progress = types.ModuleType("rich.progress")
    rich.progress.Progress = Progress
    monkeypatch.setitem(sys.modules, "tqdm", None)
    monkeypatch.setitem(sys.modules, "rich", rich)
    monkeypatch.setitem(sys.modules, "rich.progress", rich.progress)
    tinympc.solve_batch(prob, X0, progress=True, workers=1, chunk_size=16)
    assert calls == ["start", ("task", "solve", 40), ("advance", 7, 16), ("advance", 7, 16),
                     ("advance", 7, 8), "stop"]


@pytest.mark.parametrize("engine", ["c", "numpy"])
def test_batch_checks_the_first_transition_without_a_stage1_set(engine):
    """x_1 unconstrained, a stage-2 bound that no input in the stage-1 box reaches from some
    x0: those rows are primal infeasible from the data (the core's x0 check, as in
    TinyMPC.solve), also where ADMM's certificate has no time to prove it (max_iter=5), every
    row equal to a fresh solve."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    N = 8
    x_max = np.full((N, 2), np.inf)
    x_max[1, 1] = 0.5                      # x_2,2 = x0_2 + 0.1 u_1 >= x0_2 - 0.1
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), N, u_min=-1.0, u_max=1.0,
                              x_max=x_max)
    assert prob.x_sets.is_unconstrained(0)
    X0 = np.array([[0.0, 0.9], [0.0, 0.2], [0.3, 0.65], [0.1, 0.55]])
    settings = tinympc.Settings(engine=engine, max_iter=5)
    res = tinympc.solve_batch(prob, X0, settings, workers=2)
    assert res.status[0] == res.status[2] == "primal_infeasible"
    assert res.status[1] != "primal_infeasible" and res.status[3] != "primal_infeasible"
    assert not res.polished[0] and not res.polished[2]
    assert np.all(np.abs(res.u) <= 1.0)
    assert_rows_are_fresh_solves(res, prob, X0, settings)
