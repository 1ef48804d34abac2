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
        assert f"| {name} | 3/3 |" in text
    assert "- vs Clarabel (default)" in capsys.readouterr().out


def test_rows_report_accuracy_against_the_reference():
    rows = cones.measure(2)
    # the rocket's cones are inactive at these optima: every TinyMPC row is polished, so its
    # error is the reference's (~1e-11), whatever its eps
    for r in rows:
        if r["solver"].startswith("TinyMPC"):
            assert r["err_p99"] < 1e-8, r
    assert all(r["err_p99"] > 0 for r in rows)      # measured against the reference
    assert all(r["ok"] == r["count"] == 2 for r in rows)
