# FastDepth (Wofk et al., ICRA 2019) pruned with NetAdapt for this machine's CPU under ONNX Runtime:
# MobileNet encoder, depthwise NNConv5 decoder, additive skips, 224x224, latency-table oracle, budget half the
# initial latency, the paper's training settings (SGD, lr 0.01, momentum 0.9, weight decay 1e-4, batch 8).
# Without model.checkpoint the run first trains the reference network on the synthetic scenes (pretrain).
# Hours on a 2-core CPU; experiments/fastdepth-quick.yaml is the ten-minute version.
name: fastdepth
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
  train_samples: 4000
  val_samples: 200
  test_samples: 400
task:
  name: depth
  metric: delta1
resource:
  oracle: lut
  table: latency_tables/fastdepth-ort-cpu-2t.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.5
pretrain:
  steps: 6000
  batch_size: 8
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  schedule: cosine
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.025
  decay: 0.96
  max_iterations: 60
  selection: accuracy
  short_term:
    steps: 100
    batch_size: 8
    lr: 0.001
    schedule: constant
  long_term:
    steps: 3000
    batch_size: 8
    lr: 0.01
    schedule: cosine
  uniform_baseline: [0.9, 0.8, 0.7, 0.6]
