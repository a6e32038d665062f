"""The Lightning / Hydra layer: datasets from configs, the correspondence run, its outputs."""
