# unet, CPU quick variant: half-size images, 128 px crops, few epochs (vine train fit --config THIS --data.path FILE.h5)
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 30
  log_every_n_steps: 5
  default_root_dir: runs
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: unet-quick
model:
  arch: unet
  num_classes: 6
  arch_kwargs: {base: 8, depth: 4}
  lr: 0.002
  weight_decay: 1.0e-4
  loss: ce+dice
  class_weights: null
  input_scale: 0.5
data:
  scale: 0.5
  crop: 128
  augment: geometric
  rare_crops: 0.5
  batch_size: 8
  num_workers: 0
  seed: 0
  split: [0.7, 0.2, 0.1]
  split_by: image
