"""`python -m tinympc bench --cones`: the cone family against the conic peers writes its
table (rows for every solver, errors against the reference) into a document."""

import re

import pytest

pytest.importorskip("cvxpy")

from tinympc import bench  # noqa: E402
from tinympc.bench import cones  # noqa: E402


def test_cone_bench_writes_its_table(tmp_path, capsys):
    doc = tmp_path / "cones.md"
    doc.write_text(f"# t\n\n{cones.DOC_BEGIN}\nSTALE TABLE\n{cones.DOC_END}\n")
    assert bench.main(["--cones", "--states", "3", "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert "STALE TABLE" not in text
    for name in ("TinyMPC (eps 1e-3)", "TinyMPC (eps 1e-8)",
                 "TinyMPC (eps 1e-3, rho_scaling auto)", "Clarabel (default)",
                 "SCS (eps 1e-6)"):
        assert f"| {name} | 3/3 |" in text       # the official family finds its 3 states
    # the active family's and the landing's tables follow
    assert "**Thrust cone 0.05 (active on the first stages)**" in text
    assert "**The landing (states of the demo's closed loop" in text
    assert text.count("| TinyMPC (eps 1e-3) |") == 3
    out = capsys.readouterr().out
    # the target per setting of TinyMPC, against each peer, per family
    assert out.count("- vs Clarabel (default)") == 6
    # at the defaults and with rho_scaling auto, whichever tolerance's row is the fastest
    assert len(re.findall(r"\): TinyMPC \(eps 1e-\d\) is ", out)) == 6
    assert len(re.findall(r"\): TinyMPC \(eps 1e-\d, rho_scaling auto\) is ", out)) == 6


@pytest.mark.parametrize("family", cones.FAMILIES)
def test_rows_report_accuracy_against_the_reference(family):
    rows = cones.measure(2, family=family)
    assert len(rows) == 2 * len(cones.TOLERANCES) + 2
    tiny = [r for r in rows if r["solver"].startswith("TinyMPC")]
    if family != "landing":
        # every TinyMPC row is polished (on the active thrust cone too), so its error is
        # the reference's (~1e-11), whatever its eps and setting
        for r in tiny:
            assert r["err_p99"] < 1e-8 and r["ok"] == r["count"] == 2, r
    else:
        # with a penalty per side every state is polished; at the defaults some stop at
        # max_iter at the looser tolerances: counted as such, never as solved
        for r in tiny:
            if "rho_scaling auto" in r["solver"]:
                assert r["ok"] == r["count"] == 2, r
            if r["ok"] == r["count"]:
                assert r["err_p99"] < 1e-6, r     # the reference's floor here: ~2e-7
    assert all(r["err_p99"] > 0 for r in rows)      # measured against the reference
    assert all(r["ok"] == r["count"] == 2 for r in rows if not r["solver"].startswith("Tiny"))


def test_active_family_has_its_thrust_cone_active():
    import numpy as np

    import tinympc
    from tinympc.experiments import rocket

    cfg = rocket.CONFIGS["feasible"]
    prob = rocket.problem(**cfg, thrust_cone=cones.ACTIVE_THRUST_CONE)
    prob.set_references(x_ref=rocket.reference_trajectory(0, cfg["horizon"]))
    sol = tinympc.TinyMPC(prob, rho_scaling="auto", warm_start=False).solve(
        cones.initial_states(1)[0])
    assert sol.polished
    u = sol.u[0]
    assert abs(np.linalg.norm(u[:2]) - cones.ACTIVE_THRUST_CONE * u[2]) <= 1e-9 * 100
    assert -sol.u_cone_dual[0, 2] / cones.ACTIVE_THRUST_CONE > 1e-3    # its multiplier


def test_landing_states_are_the_demo_loop_spread_over_the_descent():
    """The landing family's states are states of the demo's closed loop, the first and the
    last of them included, each with its step's reference."""
    import numpy as np

    from tinympc.experiments import rocket

    prob, states = cones.cases("landing", 4)
    loop = rocket.landing("feasible", reference=False)
    steps = [int(np.flatnonzero(np.all(loop["x"][:-1] == x0, axis=1))[0])
             for x0, _, _ in states]
    assert steps == [0, 30, 59, 89]
    for (x0, x_ref, _), k in zip(states, steps):
        assert np.array_equal(x_ref, rocket.reference_trajectory(k, 20))
