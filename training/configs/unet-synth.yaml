# The shipped checkpoint training/checkpoints/unet-synth.ckpt (--ckpt_path unet-synth) was
# trained with exactly this (CPU, see checkpoints/README.md for the time):
#   vine data synth train.h5 --scans 24 --seed 5 --preset small --sign-rate 0.8
#   vine train fit --config unet-synth --data.path train.h5
#   python -m training.export runs/unet-synth/version_0/checkpoints/best-NNN.ckpt training/checkpoints/unet-synth.ckpt
# One stage: with the 16-channel top block (top_width) it learns leaf and sign too.
# Class imbalance: Dice + cross-entropy (unweighted, as nnU-Net), and half the crops placed
# around a pixel of a rare class (post, cordon, leaf, sign); 256 px crops at full size and
# depth 5, so a crop shows whether a vertical stem is a trunk (it joins the cordon) or the
# post (it goes on above the wire): the two look alike in colour and texture.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 30
  gradient_clip_val: 1.0
  limit_val_batches: 1.0
  check_val_every_n_epoch: 3
  log_every_n_steps: 10
  default_root_dir: runs
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: unet-synth
model:
  arch: unet
  num_classes: 6
  arch_kwargs: {base: 8, depth: 5, top_width: 16}
  loss: ce+dice
  class_weights: null
  lr: 0.002
  weight_decay: 1.0e-4
  input_scale: 1.0
data:
  scale: 1.0
  crop: 256
  augment: geometric
  rare_crops: 0.5
  batch_size: 4
  num_workers: 1
  seed: 0
  split: [0.7, 0.2, 0.1]
  split_by: scan
