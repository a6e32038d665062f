"""Every config combination the README shows composes and resolves, without running anything
(as lightning-hydra-template's test_configs.py): a renamed key or group fails here, not in a run."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

CONF = str(Path(__file__).resolve().parents[1] / "conf")

TRAIN_OVERRIDES = [
    [],
    ["method=fmnet", "structure=FC"],
    ["experiment=fmnet_quick", "structure=FC"],
    ["method=icp", "structure=FC"],
    ["method=fm_procrustes", "structure=TCM"],
    ["method=fm_optimization", "structure=TCL"],
    ["method=fmnet", "structure=all", "ssm.fit.reg_weight=1e-6"],
    ["hydra/launcher=joblib_local", "method=icp", "structure=TCM"],
    ["hydra/launcher=slurm", "method=icp", "structure=FB"],
    ["method=fmnet", "model/extractor=edgeconv", "model.supervision=gt", "structure=TCL"],
    ["method=fmnet", "model/extractor=gcn", "structure=TB"],
    ["method=icp", "structure=all", "data.n_subjects=20"],
    ["data=folder", "data.root=/some/dataset", "method=icp", "structure=FB"],
    ["data=oai_zib", "data.root=/some/OAI-ZIB", "method=icp", "structure=TCM"],
    ["descriptor=fpfh"], ["descriptor=hks"], ["descriptor=wks"],
    ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "method=fmnet"],
    ["trainer=gpu", "method=fmnet"],
    ["callbacks.ssm=null"],
    ["data=phantom_realistic", "method=deep_fmap", "structure=TCM"],
]


def _compose(config_name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        # paths.output_dir is Hydra's run directory, which only exists inside a run
        cfg = compose(config_name=config_name, overrides=[*overrides, "paths.output_dir=/tmp/kneefm-config-test"])
        OmegaConf.resolve(cfg)
        return cfg


@pytest.mark.parametrize("overrides", TRAIN_OVERRIDES, ids=lambda o: " ".join(o) or "defaults")
def test_train_configs_compose_and_resolve(overrides):
    cfg = _compose("train", overrides)
    from kneefm.analysis import SSMParams
    from kneefm.correspondence.matchers import matcher_class

    cls = matcher_class(cfg.method.name)             # every method config names a registered matcher
    if cls.trainable:
        assert "model" in cfg and cfg.trainer.max_steps > 0
    SSMParams.from_config(OmegaConf.to_container(cfg.ssm))  # the SSM settings are valid
    assert set(cfg.structure.structures) <= {"FB", "TB", "FC", "TCM", "TCL"}


def test_every_method_config_is_a_registered_method_and_back():
    from kneefm.correspondence.matchers import registered_methods

    configs = {p.stem for p in (Path(CONF) / "method").glob("*.yaml")}
    assert configs == set(registered_methods())


@pytest.mark.parametrize("overrides", [["run=/some/run"], ["run=/some/run", "ssm.fit.reg_weight=1e-2"]])
def test_eval_config_composes(overrides):
    cfg = _compose("eval", overrides)
    assert cfg.run == "/some/run" and "ssm" in cfg


@pytest.mark.parametrize("override,message", [("ssm.fit.reg_wieght=1", "reg_wieght"),
                                              ("ssm.variance=high", "variance"),
                                              ("ssm.specificity.n_samples=many", "n_samples")])
def test_bad_ssm_settings_are_named(override, message):
    from kneefm.errors import KneeFMError
    from kneefm.runs.config_schema import validate_ssm

    validate_ssm(_compose("train", [])["ssm"])                 # the defaults are valid
    with pytest.raises(KneeFMError, match=message):
        validate_ssm(_compose("train", [f"+{override}" if "wieght" in override else override])["ssm"])


def test_every_row_of_the_correspondence_ablation_composes_quick_or_not():
    """experiments/correspondence_ablation.py: each row's overrides, with and without --quick, are a
    valid train.py configuration (a classical row has no ``model`` to set)."""
    from experiments.correspondence_ablation import ROWS, quick_overrides
    from kneefm.runs.config_schema import validate_config

    for name, (_, overrides) in ROWS.items():
        for extra in ([], quick_overrides(name)):
            cfg = _compose("train", [*overrides, "structure=all", "callbacks.ssm=null", *extra])
            validate_config(cfg)
