"""The rocket-landing experiment (official example's model, thrust and glide cones): the
feasible configuration is solved at every step, inside box and cones, at Clarabel's first
input; the official one becomes infeasible, and the status says so when Clarabel does."""

import numpy as np
import pytest

pytest.importorskip("cvxpy")

from tinympc.experiments import rocket  # noqa: E402


def test_feasible_landing_is_solved_inside_its_cones():
    rec = rocket.landing("feasible", steps=25)
    assert rec["status"] == ["solved"] * 25
    assert all(s.startswith("optimal") for s in rec["ref_status"])
    # eps 1e-6 relative to thrusts of ~100 N
    assert np.nanmax(rec["error"]) <= 2e-3
    assert rec["thrust_margin"].min() >= -1e-9 and rec["glide_margin"].min() >= -1e-6
    prob = rocket.problem(**rocket.CONFIGS["feasible"])
    assert np.all(rec["u"] >= prob.u_sets.lower[0]) and np.all(rec["u"] <= prob.u_sets.upper[0])


def test_official_configuration_reports_its_infeasibility():
    rec = rocket.landing("official", steps=22)
    first = next(i for i, s in enumerate(rec["status"]) if s != "solved")
    assert 10 <= first <= 21 and rec["status"][first] == "primal_infeasible"
    assert rec["ref_status"][first] == "infeasible"
    assert all(s.startswith("optimal") for s in rec["ref_status"][:first - 1])
    row = rec["summary"]
    assert row["first step not solved"] == f"{first} (primal_infeasible)"


def test_rocket_rejects_an_unknown_configuration():
    with pytest.raises(ValueError, match="config must be one of"):
        rocket.landing("moon")
