"""Per-vertex shape descriptors behind one interface: ``Shape -> (n, d) float32``.

``compute_descriptor(name, shape, cache_dir=None, **params)`` with ``name`` one of
``"shot"`` (352), ``"fpfh"`` (33), ``"hks"`` (16), ``"wks"`` (100), ``"xyz"`` (3), or a
combination such as ``"shot+hks"`` (concatenated in the order named). New descriptors join
the registry :data:`DESCRIPTORS` with the :func:`register_descriptor` decorator.
"""

from kneefm.descriptors.registry import DESCRIPTORS, compute_descriptor, parse_descriptor_name, register_descriptor
from kneefm.descriptors.shot_descriptor import SHOT_DIM, local_reference_frames, shot, shot_histograms
from kneefm.descriptors.fpfh_descriptor import FPFH_DIM, fpfh
from kneefm.descriptors.spectral_signatures import (heat_kernel_signature, hks, hks_times, wave_kernel_signature, wks,
                                         wks_energies)
from kneefm.descriptors.coordinates import xyz

__all__ = [
    "DESCRIPTORS", "compute_descriptor", "parse_descriptor_name", "register_descriptor",
    "shot", "fpfh", "hks", "wks", "xyz", "SHOT_DIM", "FPFH_DIM",
    "local_reference_frames", "shot_histograms",
    "heat_kernel_signature", "hks_times", "wave_kernel_signature", "wks_energies",
]
