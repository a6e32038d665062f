_target_: pytorch_lightning.Trainer
accelerator: cpu
devices: 1
max_epochs: 20
deterministic: true
log_every_n_steps: 10
enable_model_summary: false
default_root_dir: ${paths.output_dir}
