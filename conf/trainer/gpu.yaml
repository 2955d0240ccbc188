# One GPU, in the stage's precision (VAE: 32-true, UNet: bf16-mixed; stage.precision).
defaults:
  - default
  - _self_
accelerator: gpu
devices: 1
