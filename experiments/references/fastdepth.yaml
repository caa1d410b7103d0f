# The reference FastDepth network the flagship, mid and quick experiments prune: MobileNet encoder, depthwise
# NNConv5 decoder, additive skips, trained from scratch at 224x224 on the synthetic scenes (no ImageNet weights
# can be had here). AdamW with a cosine schedule; scored on the val and test splits every 1000 steps
# (learning_curve.csv) with a state to resume from. Reproduce with
#   netadapt train experiments/references/fastdepth.yaml --out runs/reference-fastdepth   (add --resume after a stop)
name: reference-fastdepth
seed: 0
device: auto
input_size: [224, 224]
model:
  name: fastdepth
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
data:
  name: synthetic
  train_samples: 50000
  val_samples: 200
  test_samples: 1000
task:
  name: depth
  metric: delta1
pretrain:
  steps: 6000
  batch_size: 8
  optimizer: adamw
  lr: 0.001
  weight_decay: 0.0001
  schedule: cosine
  warmup_steps: 200
  eval_every: 1000
