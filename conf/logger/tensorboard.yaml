# Runs are grouped by structure; the version names the method, so
# `tensorboard --logdir logs` shows methods side by side under identical tags.
_target_: pytorch_lightning.loggers.TensorBoardLogger
save_dir: ${paths.log_dir}/tensorboard
name: ${structure.name}
version: ${method.name}_${now:%Y%m%d-%H%M%S-%f}
default_hp_metric: false
