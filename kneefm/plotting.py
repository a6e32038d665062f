"""Matplotlib figures as image arrays (headless, Agg), for TensorBoard and reports."""

from __future__ import annotations

import numpy as np


def figure_to_array(fig) -> np.ndarray:
    """Render a matplotlib figure to an (H, W, 3) uint8 array and close it."""
    import matplotlib.pyplot as plt

    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img


def matrix_image(matrix: np.ndarray, title: str = "", xlabel: str | None = None,
                 ylabel: str | None = None) -> np.ndarray:
    """A signed matrix (e.g. a functional map C, rows = destination basis) as an (H, W, 3) uint8 image,
    coloured on a symmetric diverging scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3.6), dpi=80)
    vmax = float(np.abs(matrix).max()) or 1.0
    im = ax.imshow(matrix, cmap="RdBu_r", vmin=-vmax, vmax=vmax)
    fig.colorbar(im, ax=ax, fraction=0.046)
    ax.set_title(title)
    if xlabel:
        ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    return figure_to_array(fig)
