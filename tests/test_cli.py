"""The command line's help is plain text and lists every mode."""

import pytest

from tinympc.__main__ import main


def _help(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"], ["bench", "--help"],
                                  ["bench", "--mcu", "--help"], ["bench", "--batch", "--help"]])
def test_help_has_no_restructuredtext_markup(capsys, argv):
    out = _help(capsys, argv)
    assert out.startswith("usage: python -m tinympc")
    assert "``" not in out and ":func:" not in out and ":mod:" not in out


def test_bench_help_lists_mcu_and_mcu_help_is_the_mcu_benchmark(capsys):
    out = _help(capsys, ["bench", "--help"])
    assert "--mcu" in out and "emulated Cortex-M4F" in out
    out = _help(capsys, ["bench", "--mcu", "--help"])
    assert out.startswith("usage: python -m tinympc bench --mcu")
    assert "--no-osqp" in out
    assert "--mcu" in _help(capsys, ["--help"])


def test_bench_help_lists_batch_and_batch_help_is_the_batch_benchmark(capsys):
    out = _help(capsys, ["bench", "--help"])
    assert "--batch" in out and "the batch benchmark instead" in out
    out = _help(capsys, ["bench", "--batch", "--help"])
    assert out.startswith("usage: python -m tinympc bench --batch")
    assert "--states" in out and "--no-dask" in out and "near hover" in out
    assert "--batch" in _help(capsys, ["--help"])
