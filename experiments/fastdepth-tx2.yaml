# FastDepth pruned with NetAdapt for a Jetson TX2's GPU, from a workstation: the flagship's schedule
# (experiments/fastdepth.yaml) priced on the estimated TX2 GPU table (latency_tables/tx2-gpu-estimated.csv: a
# roofline per kernel calibrated on the FastDepth paper's TX2 rows, an ESTIMATE, docs/latency.md). The table
# names the target; resource.backend/device/threads configure only the end-of-run timing on this machine. With a
# table measured on the device (netadapt build-lut on the Jetson), set resource.table to it instead.
name: fastdepth-tx2
seed: 0
device: auto
input_size: [224, 224]
model:
  name: fastdepth
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
  checkpoint: experiments/references/fastdepth.pt
data:
  name: synthetic
  train_samples: 50000
  val_samples: 100
  test_samples: 1000
task:
  name: depth
  metric: delta1
resource:
  oracle: lut
  table: latency_tables/tx2-gpu-estimated.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.5
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.025
  decay: 0.96
  max_iterations: 60
  selection: accuracy
  top_k: 3
  bn_batches: 4
  short_term:
    steps: 20
    batch_size: 8
    optimizer: adamw
    lr: 0.0001
    weight_decay: 0.0001
    schedule: constant
    distill: 1.0
  long_term:
    steps: 1500
    batch_size: 8
    optimizer: adamw
    lr: 0.0003
    weight_decay: 0.0001
    schedule: cosine
    warmup_steps: 100
    distill: 1.0
  uniform_baseline: [0.9, 0.8, 0.7, 0.6]
