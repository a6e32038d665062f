# SSMs after the correspondence run (kneefm.callbacks.SSMCallback), configured by the ssm group.
# Use with `callbacks=ssm`, or add to another callbacks file with `defaults: [ssm]`.
ssm:
  _target_: kneefm.callbacks.SSMCallback
  _convert_: all
  ssm: ${ssm}
  hparams:
    method: ${method.name}
    structure: ${structure.name}
    seed: ${seed}
