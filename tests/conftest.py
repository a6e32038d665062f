"""Shared fixtures: small analytic meshes and voxel masks."""

from __future__ import annotations

import numpy as np
import pytest

from kneefm.runs.preflight import register_resolvers
from tests.helpers.meshes import icosphere  # noqa: F401  (re-exported for older imports)

register_resolvers()   # ${kneefm_run_id:}, ${kneefm_on_terminal:}: as train.py does before composing a config


@pytest.fixture
def sphere_mesh():
    return icosphere(4)


def ellipsoid_mask(shape=(80, 80, 80), spacing=(1.0, 1.0, 1.0), radii=(30.0, 25.0, 20.0), centre=None):
    """Boolean voxel ellipsoid and its axis-aligned affine (voxel centre -> mm)."""
    spacing = np.asarray(spacing, float)
    centre = np.asarray(shape, float) * spacing / 2 if centre is None else np.asarray(centre, float)
    grids = np.meshgrid(*[np.arange(n) * s for n, s in zip(shape, spacing)], indexing="ij")
    r = sum(((g - c) / rad) ** 2 for g, c, rad in zip(grids, centre, radii))
    affine = np.diag([*spacing, 1.0])
    return r <= 1.0, affine


@pytest.fixture
def rng():
    """A seeded generator (a test module may override it with its own seed)."""
    return np.random.default_rng(1234)
