"""Small, coarse phantom datasets for tests (1.2 mm voxels: seconds to generate and mesh)."""

from kneefm.data.folder import LabelMapFolder
from kneefm.data.phantom import PhantomConfig, generate_phantom


def coarse_phantom(tmp_path_factory, n_subjects: int, seed: int) -> LabelMapFolder:
    """A phantom of ``n_subjects`` at 1.2 mm in a fresh temporary folder, read as a dataset."""
    root = tmp_path_factory.mktemp("phantom")
    generate_phantom(root, PhantomConfig(n_subjects=n_subjects, seed=seed, spacing=(1.2, 1.2, 1.2)))
    return LabelMapFolder(root)
