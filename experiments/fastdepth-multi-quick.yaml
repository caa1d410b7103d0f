# Three targets at once at the quick run's scale (about ten minutes on a 2-core CPU): a Jetson TX2's GPU
# (the estimated table, latency_tables/tx2-gpu-estimated.csv, an ESTIMATE: docs/latency.md) at most 60% of
# its initial latency, this CPU under ONNX Runtime (its measured table) at most 50%, and a MAC cap of
# 0.45 GMACs. The run stops when all three are met (docs/netadapt.md, several targets).
name: fastdepth-multi-quick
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
  backend: onnxruntime
  device: cpu
  threads: 2
  repeats: 200
  targets:
    - {name: tx2, oracle: lut, table: latency_tables/tx2-gpu-estimated.csv, budget: 0.6}
    - {name: cpu, oracle: lut, table: latency_tables/fastdepth-ort-cpu-2t.csv, budget: 0.5}
    - {name: macs, oracle: macs, budget: "0.45 GMACs"}
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.08
  decay: 0.96
  max_iterations: 14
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
