"""kneefm: statistical shape models of the knee complex from classical and deep functional maps.

Stages (each a subpackage of plain numpy / torch functions, see ``../shared/DESIGN.md``):
``data`` -> ``geometry`` -> ``descriptors`` -> ``correspondence`` -> ``models`` -> ``ssm``
-> ``evaluation``; ``callbacks`` and ``train.py`` are the thin Lightning / Hydra layers.
"""

__version__ = "0.1.0"
