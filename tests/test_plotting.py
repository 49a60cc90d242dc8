"""`pglab.plotting.save_figure`: atomic writes in the path's format, pyplot figures closed."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from pglab.plotting import save_figure  # noqa: E402


def test_pyplot_figure_is_written_and_closed(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    path = save_figure(fig, tmp_path / "sub" / "line.png")
    assert path == tmp_path / "sub" / "line.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)
    assert [p.name for p in path.parent.iterdir()] == ["line.png"]  # no temporary left


def test_bare_figure_takes_the_suffix_format(tmp_path):
    fig = Figure()
    fig.subplots().plot([0, 1], [0, 1])
    assert save_figure(fig, tmp_path / "line.svg").read_text().lstrip().startswith("<?xml")
    assert save_figure(fig, tmp_path / "noext").read_bytes()[:4] == b"\x89PNG"
