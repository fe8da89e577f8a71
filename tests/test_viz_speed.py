"""The figures' cheaper layout and save (viz.plotting._save, _tight_layout) give the pixels
of the plain Matplotlib calls: ``fig.tight_layout(rect=rect)`` then ``fig.savefig``."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from pkmcross.viz import plotting  # noqa: E402


def _figure():
    """A figure with what the figures hold: log, symlog and twin axes, rotated axis-anchored
    text, legends beside and below the axes, a suptitle."""
    x = np.geomspace(1e-4, 1.0, 400)
    fig, axes = plt.subplots(1, 3, figsize=(12.0, 4.5))
    a, b, c = axes
    a.plot(x, 1 / x, label="1/x")
    a.set_xscale("log")
    a.set_yscale("log")
    a.grid(True, which="both", alpha=0.25)
    a.text(1e-2, 0.02, " ε = 2ε_s ", transform=a.get_xaxis_transform(), rotation=90,
           va="bottom", ha="right", fontsize=8)
    a.set_title("(a) two lines\nof title", fontsize=10)
    b.plot(x, np.sin(40 * x) * 1e4, label="sin")
    b.set_yscale("symlog", linthresh=1.0)
    b.set_ylabel("effort [N·m]\n(symlog)")
    b.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    c.plot(x, x ** 2, "-o", ms=2, label="x²")
    c2 = c.twinx()
    c2.plot(x, np.sqrt(x), color="tab:green", label="√x")
    c2.set_ylabel("twin axis [deg]", color="tab:green")
    c.legend(*a.get_legend_handles_labels(), loc="upper center", bbox_to_anchor=(0.5, -0.13),
             ncol=2)
    fig.legend(*b.get_legend_handles_labels(), loc="lower center", ncol=3)
    fig.suptitle("A suptitle\nof two lines", fontsize=11)
    return fig


def _pixels(path):
    return np.asarray(Image.open(path).convert("RGBA"))


def _plain(fig, path, dpi, rect=None):
    fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


@pytest.mark.parametrize("rect", [None, (0, 0.07, 1, 1), (0, 0.14, 1, 0.95)])
def test_save_gives_the_pixels_of_tight_layout_then_savefig(tmp_path, rect):
    fig = _figure()
    _plain(fig, tmp_path / "plain.png", 110, rect)
    fig = _figure()
    plotting._save(fig, tmp_path / "fast.png", 110, rect=rect)
    plain, fast = _pixels(tmp_path / "plain.png"), _pixels(tmp_path / "fast.png")
    assert plain.shape == fast.shape
    assert np.array_equal(plain, fast), f"{int(np.any(plain != fast, -1).sum())} pixels differ"


@pytest.mark.parametrize("rect", [None, (0, 0.07, 1, 1), (0.02, 0.10, 0.98, 0.96)])
def test_tight_layout_gives_the_same_subplot_parameters(rect):
    fig = _figure()
    fig.tight_layout(rect=rect)
    plain = [ax.get_position().bounds for ax in fig.axes]
    plt.close(fig)
    fig = _figure()
    plotting._tight_layout(fig, rect)
    fast = [ax.get_position().bounds for ax in fig.axes]
    # the memo is for the one call: every Axes measures itself again afterwards
    assert not any("get_tightbbox" in vars(ax) for ax in fig.axes)
    plt.close(fig)
    assert fast == plain          # bitwise


def test_save_leaves_no_layout_engine_to_redraw_with(tmp_path, monkeypatch):
    """One draw of the figure per save (Matplotlib draws twice with a layout engine set)."""
    draws = []
    real = matplotlib.figure.Figure.draw
    monkeypatch.setattr(matplotlib.figure.Figure, "draw",
                        lambda self, r: (draws.append(1), real(self, r))[1])
    plotting._save(_figure(), tmp_path / "f.png", 80, rect=(0, 0.07, 1, 1))
    assert len(draws) == 1
