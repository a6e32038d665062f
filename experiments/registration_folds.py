"""Registered-mesh defects and error with and without relaxing collapsed faces (same matcher, same pairs).

    python experiments/registration_folds.py icp FC 8 [phantom root]   # method, structure, subjects

The phantom root defaults to the 60-subject phantom a default train.py run writes
(``data/phantom_n60_seed0``); the template is its default (``phantom_029``).
"""
import sys, time
from pathlib import Path
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import numpy as np
import kneefm.correspondence.matchers as M
from kneefm.correspondence.surface_points import registration_quality
from kneefm.data.folder import LabelMapFolder
from kneefm.descriptors import compute_descriptor
from kneefm.geometry.pipeline import ShapeParams, prepare_shape
from kneefm.runs.datasets import ground_truth_for

method, S, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
ds = LabelMapFolder(sys.argv[4] if len(sys.argv) > 4 else ROOT / 'data' / 'phantom_n60_seed0')
gt = ground_truth_for(ds)
tid, cache = 'phantom_029', ROOT / 'data' / 'cache'
T = prepare_shape(ds, tid, S, ShapeParams(), cache)
relax = M.relax_collapsed_faces
from omegaconf import OmegaConf
mcfg = OmegaConf.merge({'shape': {'k': 35}}, {'m': OmegaConf.load(ROOT / 'conf' / 'method' / f'{method}.yaml')})
params = OmegaConf.to_container(mcfg.m.get('params', {}), resolve=True) or {}
matcher = M.get_matcher(method, **params)
F_T = compute_descriptor('shot', T, cache_dir=cache) if method != 'icp' else None
rows = []
for sid in [i for i in ds.ids if i != tid][:n]:
    Sh = prepare_shape(ds, sid, S, ShapeParams(), cache)
    F_S = compute_descriptor('shot', Sh, cache_dir=cache) if method != 'icp' else None
    true = gt.map_points(T.verts, tid, sid)
    out = []
    for on in (False, True):
        M.relax_collapsed_faces = relax if on else (lambda s, *a, **k: s)
        t0 = time.perf_counter(); r = matcher.match(T, Sh, F_T, F_S); dt = time.perf_counter() - t0
        P = r.registered_points(Sh)
        q = registration_quality(P, T.faces, self_intersections=False)
        out += [np.linalg.norm(P - true, axis=1).mean(), q['zero_area_face_rate'] * 100, q['duplicate_rate'] * 100, dt]
    rows.append(out)
    print(sid, np.round(out, 3), flush=True)
r = np.array(rows)
print(f"{method} {S} n={n}: error {r[:,0].mean():.3f} -> {r[:,4].mean():.3f} mm; zero-area {r[:,1].mean():.2f} -> {r[:,5].mean():.2f} % (max {r[:,1].max():.2f} -> {r[:,5].max():.2f}); duplicates {r[:,2].mean():.2f} -> {r[:,6].mean():.2f} %; s/pair {r[:,3].mean():.3f} -> {r[:,7].mean():.3f}")
