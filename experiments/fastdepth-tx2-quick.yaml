# The TX2 target at the quick run's scale (a few minutes on a 2-core CPU): experiments/fastdepth-quick.yaml priced
# on the estimated TX2 GPU table (latency_tables/tx2-gpu-estimated.csv, an ESTIMATE, docs/latency.md) instead of
# this CPU's. The summary reports the TX2 milliseconds before and after, and beside them the end-to-end timing of
# both networks on this machine (ONNX Runtime), which is a different device.
name: fastdepth-tx2-quick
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
  val_samples: 32
  test_samples: 100
task:
  name: depth
  metric: delta1
resource:
  oracle: lut
  table: latency_tables/tx2-gpu-estimated.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.6
  repeats: 200
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.08
  decay: 0.96
  max_iterations: 8
  selection: accuracy
  top_k: 2
  bn_batches: 2
  short_term:
    steps: 5
    batch_size: 8
    optimizer: adamw
    lr: 0.0001
    schedule: constant
    distill: 1.0
  long_term:
    steps: 200
    batch_size: 8
    optimizer: adamw
    lr: 0.0003
    schedule: cosine
    warmup_steps: 20
    distill: 1.0
  uniform_baseline: [0.9, 0.8, 0.7]
