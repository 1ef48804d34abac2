"""docs/experiments.md is written by ``python -m tinympc experiments --doc``."""

import pathlib
import re

from tinympc.experiments import document

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "experiments.md"


def test_doc_has_every_block_once_in_order_and_its_plots_exist():
    text = DOC.read_text()
    positions = []
    for key in document.SECTIONS:
        begin, end = document.markers(key)
        assert text.count(begin) == 1 and text.count(end) == 1, key
        assert text.index(begin) < text.index(end)
        positions += [text.index(begin), text.index(end)]
    assert positions == sorted(positions)
    links = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert links
    from PIL import Image
    for link in links:
        assert (DOC.parent / link).is_file(), link
        with Image.open(DOC.parent / link) as im:     # written by the command's doc style
            assert im.mode == "P", link


def test_doc_style_writes_small_palette_pngs_and_restores_the_defaults(tmp_path):
    from PIL import Image
    from tinympc.experiments import plots
    dpi = plots.DPI
    plt = plots._plt()
    with plots.doc_style(dpi=50, colors=16):
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.plot([0, 1], [0, 1])
        path = plots._save(fig, str(tmp_path), "a.png")
    with Image.open(path) as im:
        assert im.mode == "P" and im.size == (200, 100) and len(im.getcolors(256)) <= 16
    assert plots.DPI == dpi and plots.PALETTE_COLORS == 0
    fig, ax = plt.subplots(figsize=(4, 2))
    with Image.open(plots._save(fig, str(tmp_path), "b.png")) as im:
        assert im.mode == "RGBA" and im.size == (4 * dpi, 2 * dpi)
