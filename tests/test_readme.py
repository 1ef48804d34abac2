import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_readme_has_exactly_two_setup_commands_and_ci_runs_the_test_one():
    text = (ROOT / "README.md").read_text()
    head = text.split("## ")[0]
    blocks = re.findall(r"```bash\n(.*?)\n```", head, flags=re.S)
    assert len(blocks) == 2
    assert "python -m tinympc demo" in blocks[0]
    assert "pytest" in blocks[1]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "grep -m1 -E '^python3 -m venv .* pytest' README.md" in ci
    assert re.search(r"^python3 -m venv .* pytest", text, flags=re.M).group(0) == blocks[1]


# device names Windows reserves in every directory, with any extension (aux.py, con.txt, ...)
_WINDOWS_RESERVED = {"con", "prn", "aux", "nul", *(f"com{i}" for i in range(1, 10)),
                     *(f"lpt{i}" for i in range(1, 10))}


def _package_and_test_files():
    for top in ("tinympc", "tests", "docs", "examples"):
        yield from (p for p in (ROOT / top).rglob("*") if "__pycache__" not in p.parts)


def test_no_file_name_is_reserved_on_windows():
    bad = [str(p.relative_to(ROOT)) for p in _package_and_test_files()
           if p.name.split(".")[0].lower() in _WINDOWS_RESERVED]
    assert bad == []


def test_the_demo_writes_into_a_git_ignored_folder_and_nothing_there_is_tracked():
    import shutil
    import subprocess

    from tinympc.demos import DEFAULT_OUT

    ignored = (ROOT / ".gitignore").read_text().split()
    assert f"/{DEFAULT_OUT}/" in ignored
    if shutil.which("git") and (ROOT / ".git").exists():
        tracked = subprocess.run(["git", "ls-files", DEFAULT_OUT], cwd=ROOT, capture_output=True,
                                 text=True, check=True).stdout
        assert tracked == ""


def test_the_defaults_of_each_entry_point_are_documented_as_set():
    import pytest

    from tinympc import Settings

    d = Settings._defaults
    assert d["abs_pri_tol"] == d["rel_pri_tol"] == 1e-3 and d["max_iter"] == 500
    readme = (ROOT / "README.md").read_text()
    assert "`eps_abs = eps_rel = 1e-3`,\n`max_iter = 500`" in readme
    pytest.importorskip("cvxpy")
    from tinympc.cvxpy_plugin.solver import CVXPY_OSQP_DEFAULTS

    assert CVXPY_OSQP_DEFAULTS == {"eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 10000}
    doc = (ROOT / "docs" / "cvxpy.md").read_text()
    assert "`eps_abs = eps_rel = 1e-5` and `max_iter = 10000`" in doc
    assert "1e-5 and 10000" in readme
