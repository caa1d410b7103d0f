# FastDepth pruned with NetAdapt end to end in about ten minutes on a 2-core CPU: the same pipeline as
# fastdepth.yaml, scaled down (128x128 synthetic scenes, short pretraining, short fine-tunes, MAC budget).
name: fastdepth-quick
seed: 0
device: auto
input_size: [128, 128]
model:
  name: fastdepth
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
data:
  name: synthetic
  train_samples: 400
  val_samples: 48
  test_samples: 64
task:
  name: depth
  metric: delta1
resource:
  oracle: macs
  budget: 0.6
pretrain:
  steps: 900
  batch_size: 8
  lr: 0.01
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.1
  decay: 0.96
  max_iterations: 6
  selection: accuracy
  short_term:
    steps: 10
    batch_size: 8
    lr: 0.001
    schedule: constant
  long_term:
    steps: 60
    batch_size: 8
    lr: 0.005
  uniform_baseline: [0.9, 0.8, 0.7]
