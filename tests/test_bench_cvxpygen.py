"""`python -m tinympc bench --cvxpygen`: the generated solve, the standard TINYMPC path and
OSQP's DPP re-solve on one closed loop, the table written into a document."""

import pytest

pytest.importorskip("cvxpy")

from tinympc import bench  # noqa: E402
from tinympc.bench import cvxpygen  # noqa: E402


def test_cvxpygen_bench_writes_its_table(tmp_path, capsys):
    doc = tmp_path / "cvxpy.md"
    doc.write_text(f"# t\n\n{cvxpygen.DOC_BEGIN}\nSTALE TABLE\n{cvxpygen.DOC_END}\n")
    args = ["--cvxpygen", "--families", "quadrotor", "--steps", "4", "--doc", str(doc)]
    assert bench.main(args) == 0
    text = doc.read_text()
    assert "STALE TABLE" not in text
    assert ("Written by `python -m tinympc bench --cvxpygen --families quadrotor --steps 4 "
            "--doc") in text
    row = next(line for line in text.splitlines() if line.startswith("| quadrotor |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:5] == ["12", "4", "20", "4"]
    assert float(cells[12]) < 1e-8            # first inputs equal to the standard path's
    assert cells[14] == "0"                   # every step solved
    assert "quadrotor: gen" in capsys.readouterr().err


def test_bad_steps_is_refused():
    with pytest.raises(SystemExit):
        bench.main(["--cvxpygen", "--steps", "1"])
