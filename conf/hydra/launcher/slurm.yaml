# SLURM through hydra-submitit-launcher (pip install -e ".[slurm]"):
#   python train.py -m +experiment=unet_stage1 hydra/launcher=slurm trainer=ddp_multinode \
#       hydra.launcher.nodes=2 trainer.num_nodes=2
# One task per GPU; Lightning's SLURMEnvironment (trainer=ddp_multinode) requeues on SIGUSR1.
defaults:
  - submitit_slurm
timeout_min: 4320
nodes: ${trainer.num_nodes}
tasks_per_node: ${trainer.devices}
gpus_per_node: ${trainer.devices}
cpus_per_task: 8
mem_gb: 256
signal_delay_s: 120
max_num_timeout: 20
name: ${stage.name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
