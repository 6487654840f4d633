# bisenet, GPU full variant: the paper's 125 epochs on full-size images with 512 px crops
# (vine train fit --config THIS --data.path FILE.h5 [--trainer.devices N --trainer.strategy ddp])
seed_everything: 0
trainer:
  accelerator: gpu
  devices: 1
  precision: 16-mixed
  max_epochs: 125
  log_every_n_steps: 10
  default_root_dir: runs
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: bisenet-full
model:
  arch: bisenet
  num_classes: 6
  arch_kwargs: {base: 32, mid: 64}
  lr: 0.002
  weight_decay: 1.0e-4
  loss: ce+dice
  class_weights: null
  input_scale: 1.0
data:
  scale: 1.0
  crop: 512
  augment: geometric
  rare_crops: 0.5
  batch_size: 8
  num_workers: 8
  seed: 0
  split: [0.7, 0.2, 0.1]
  split_by: image
