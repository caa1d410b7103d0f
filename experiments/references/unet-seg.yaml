# The reference U-Net the segmentation experiments prune: concatenative skips, residual encoder blocks, 6 classes
# of the synthetic scenes' class maps, trained from scratch at 128x128. AdamW with a cosine schedule; scored on
# the val and test splits every 1000 steps (learning_curve.csv) with a state to resume from. Reproduce with
#   netadapt train experiments/references/unet-seg.yaml --out runs/reference-unet-seg   (add --resume after a stop)
name: reference-unet-seg
seed: 0
device: auto
input_size: [128, 128]
model:
  name: unet
  base_width: 32
  num_classes: 6
data:
  name: synthetic
  train_samples: 50000
  val_samples: 200
  test_samples: 1000
task:
  name: segmentation
  metric: miou
pretrain:
  steps: 6000
  batch_size: 8
  optimizer: adamw
  lr: 0.001
  weight_decay: 0.0001
  schedule: cosine
  warmup_steps: 200
  eval_every: 1000
