"""Lightning callbacks of the run layer: SSMs built and logged after a correspondence run.

The computations live in Lightning-free modules (:mod:`kneefm.callbacks.ssm_report`,
:mod:`kneefm.callbacks.ssm_figures`, :mod:`kneefm.callbacks.reconstruction_dice`); the
callback itself (:class:`SSMCallback`) only connects them to the trainer and TensorBoard.
"""

from kneefm.callbacks.ssm_callback import SSMCallback
from kneefm.callbacks.ssm_params import ModelSpec, SSMParams
from kneefm.callbacks.ssm_report import SSMAnalysis, analyse, key_metrics, ssm_report

__all__ = ["SSMCallback", "SSMParams", "ModelSpec", "SSMAnalysis", "analyse", "ssm_report", "key_metrics"]
