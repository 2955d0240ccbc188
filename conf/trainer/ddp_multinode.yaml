# DDP across nodes (e.g. with hydra/launcher=slurm): trainer=ddp_multinode trainer.num_nodes=4
defaults:
  - ddp
  - _self_
num_nodes: 2
plugins:
  - _target_: lightning.pytorch.plugins.environments.SLURMEnvironment
    auto_requeue: true
