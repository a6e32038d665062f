# Distributed data parallel. On CPU: trainer=ddp trainer.accelerator=cpu trainer.devices=2
defaults:
  - cpu
  - _self_
accelerator: auto
devices: 2
strategy: ddp
