# The shipped checkpoint training/checkpoints/unet-synth.ckpt (--ckpt_path unet-synth) is
# unet-synth-v1 (training/configs/unet-synth.yaml: never predicted post) fine-tuned with
# exactly this on CPU, with class weights against the imbalance and larger crops that
# show a post's edges (issues 13/14):
#   vine data synth small24.h5 --scans 24 --seed 5 --preset small
#   vine train fit --config unet-synth-ft --data.path small24.h5
#   python -m training.export runs/unet-synth-ft/version_0/checkpoints/best-*.ckpt training/checkpoints/unet-synth.ckpt
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 10
  limit_train_batches: 16
  limit_val_batches: 6
  check_val_every_n_epoch: 2
  log_every_n_steps: 5
  default_root_dir: runs
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: unet-synth-ft
model:
  arch: unet
  num_classes: 6
  arch_kwargs: {base: 8, depth: 4}
  lr: 0.002
  weight_decay: 1.0e-4
  input_scale: 1.0
  init_weights: unet-synth-v1
  # background, cane, cordon, post, leaf, sign: about the inverse square root of pixel share
  class_weights: [0.3, 1.0, 1.5, 1.5, 3.0, 1.0]
data:
  scale: 1.0
  crop: 128
  augment: geometric
  batch_size: 8
  num_workers: 1
  seed: 0
  split: [0.7, 0.2, 0.1]
  split_by: scan
