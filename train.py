"""kneefm entry point: a correspondence run (training first for learned methods), then the SSM stage.

    python train.py method=icp structure=FC
    python train.py method=fmnet structure=FC
    python train.py method=deep_fmap structure=all
    python train.py -m method=icp,fm_procrustes,fm_optimization structure=FC
    python train.py data=folder data.root=/path/to/labelmaps method=icp structure=FB
    tensorboard --logdir logs
"""

import hydra
from omegaconf import DictConfig

from kneefm.runs.preflight import register_resolvers

register_resolvers()  # ${kneefm_run_id:} of the run directories, before Hydra composes the config


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    from kneefm.parallel import parallel_backend
    from kneefm.runs.entry import run_reporting_user_errors
    from kneefm.runs.train import run

    with parallel_backend(cfg.parallel.backend, cfg.parallel.address, int(cfg.n_jobs)):  # loky | dask
        return run_reporting_user_errors(run, cfg)


if __name__ == "__main__":
    main()
