# A fine-tuning recipe for the rare classes, from the shipped checkpoint (or any run of
# unet-synth.yaml): lower rate, leaf and sign weighted 5x, the rare crops on them only:
#   vine train fit --config unet-synth-tune --data.path YOUR.h5 --model.init_weights unet-synth
# It was the second stage of the previous shipped file, whose 8-channel top block learned
# no leaf in the first stage; with top_width 16 the first stage learns both
# (checkpoints/README.md). Weighting leaves 5x over-predicts them (precision 0.32 then).
seed_everything: 1
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 10
  gradient_clip_val: 1.0
  limit_val_batches: 1.0
  check_val_every_n_epoch: 2
  log_every_n_steps: 10
  default_root_dir: runs
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: unet-synth-tune
model:
  arch: unet
  num_classes: 6
  arch_kwargs: {base: 8, depth: 5, top_width: 16}
  loss: ce+dice
  class_weights: [1.0, 1.0, 1.0, 1.0, 5.0, 5.0]
  lr: 0.0005
  weight_decay: 1.0e-4
  input_scale: 1.0
data:
  scale: 1.0
  crop: 256
  augment: geometric
  rare_crops: 0.5
  rare_classes: [leaf, sign]
  batch_size: 4
  num_workers: 1
  seed: 0
  split: [0.7, 0.2, 0.1]
  split_by: scan
