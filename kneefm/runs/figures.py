"""Figures logged to TensorBoard: colour-coded correspondences."""

from __future__ import annotations

import numpy as np

from kneefm.plotting import figure_to_array


def position_colours(points: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] from each point's position normalised to the bounding box: (n, 3)."""
    lo, hi = points.min(0), points.max(0)
    return (points - lo) / np.maximum(hi - lo, 1e-9)


def correspondence_figure(template_verts: np.ndarray, subject_verts: np.ndarray, landed: np.ndarray,
                          title: str = "") -> np.ndarray:
    """Template coloured by position; subject coloured by the template colour that landed nearest.

    ``landed[i]`` is where template vertex ``i`` landed on the subject (n_template, 3).
    Corresponding points share a colour, so a correct map shows the same colour pattern on
    both shapes. Returns an (H, W, 3) uint8 image.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial import cKDTree

    colours = position_colours(template_verts)
    _, nearest = cKDTree(landed).query(subject_verts)
    subject_colours = colours[nearest]
    fig = plt.figure(figsize=(8, 4), dpi=80)
    for col, (verts, c, name) in enumerate(((template_verts, colours, "template"),
                                            (subject_verts, subject_colours, "subject"))):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        ax.scatter(verts[:, 0], verts[:, 1], verts[:, 2], c=c, s=2, linewidths=0)
        ax.set_title(name)
        ax.set_axis_off()
        ax.view_init(elev=20, azim=-60)
    if title:
        fig.suptitle(title)
    return figure_to_array(fig)
