"""kneefm entry point.

    python train.py method=icp structure=FC
    python train.py method=fmnet structure=FC
    python train.py -m method=icp,fm_procrustes,fm_optimization structure=FC
    python train.py data=folder data.root=/path/to/labelmaps method=icp structure=FB
    tensorboard --logdir logs
"""

import sys

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    from kneefm.errors import KneeFMError
    from kneefm.runs.train import run

    try:
        return run(cfg)
    except KneeFMError as exc:  # a user-facing problem: say it plainly, no traceback
        print(f"kneefm: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
