"""Write a correspondence run's outputs: ``registered.npz`` and ``metrics.json`` (DESIGN.md contract)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kneefm.cache import atomic_save_npz, atomic_write_text


def registered_arrays(subject_ids: list[str], splits: list[str], template_id: str,
                      faces: dict[str, np.ndarray], points: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Arrays of ``registered.npz``.

    Shapes:
        faces[S]: (F, 3) template faces of structure S;
        points[S]: (n_subjects, n_template_S, 3) where each template vertex landed on each
        subject, in that subject's world mm.
    """
    arrays = {"subject_ids": np.asarray(subject_ids), "split": np.asarray(splits),
              "template_id": np.asarray(template_id)}
    for s in points:
        arrays[f"{s}_template_faces"] = np.asarray(faces[s], dtype=np.int64)
        arrays[f"{s}_points"] = np.asarray(points[s], dtype=np.float32)
    return arrays


def write_registered(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    return atomic_save_npz(path, **arrays)


def write_metrics(path: str | Path, metrics: dict) -> Path:
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (np.floating, np.integer)):
            return v.item()
        if isinstance(v, np.ndarray):
            return v.tolist()
        return v

    return atomic_write_text(path, json.dumps(clean(metrics), indent=2, sort_keys=True))
