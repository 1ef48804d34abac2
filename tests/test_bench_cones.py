"""`python -m tinympc bench --cones`: the cone family against the conic peers writes its
table (rows for every solver, errors against the reference) into a document."""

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
    for name in ("TinyMPC (eps 1e-3)", "TinyMPC (eps 1e-8)", "Clarabel (default)",
                 "SCS (eps 1e-6)"):
        assert f"| {name} | 3/3 |" in text       # the official family finds its 3 states
    # the active family's table follows (its feasible draws are fewer)
    assert "**Thrust cone 0.05 (active on the first stages)**" in text
    assert text.count("| TinyMPC (eps 1e-3) |") == 2
    assert "- vs Clarabel (default)" in capsys.readouterr().out


@pytest.mark.parametrize("thrust_cone", [None, cones.ACTIVE_THRUST_CONE])
def test_rows_report_accuracy_against_the_reference(thrust_cone):
    rows = cones.measure(2, thrust_cone=thrust_cone)
    # every TinyMPC row is polished (on the active thrust cone too), so its error is the
    # reference's (~1e-11), whatever its eps
    for r in rows:
        if r["solver"].startswith("TinyMPC"):
            assert r["err_p99"] < 1e-8, r
    assert all(r["err_p99"] > 0 for r in rows)      # measured against the reference
    assert all(r["ok"] == r["count"] == 2 for r in rows)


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
