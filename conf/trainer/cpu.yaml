# Lightning Trainer. Training steps apply to trainable methods (FMNet: the paper trains 200-300
# iterations); the template-to-subject mapping of every method is one trainer.test pass.
_target_: pytorch_lightning.Trainer
accelerator: cpu
devices: 1
max_steps: 300
max_epochs: -1
val_check_interval: 50
check_val_every_n_epoch: null
deterministic: true
log_every_n_steps: 10
enable_model_summary: false
# Lightning's progress bar on a terminal only; log files get kneefm's progress lines
enable_progress_bar: ${kneefm_on_terminal:}
fast_dev_run: false
default_root_dir: ${paths.output_dir}
