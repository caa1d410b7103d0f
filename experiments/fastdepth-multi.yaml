# The flagship with three targets at once: a Jetson TX2's GPU (the estimated table, an ESTIMATE) at most 60%
# of its initial latency, this CPU (its measured table) at most 50%, and a MAC cap of 0.45 GMACs; the
# paper's schedule otherwise (experiments/fastdepth.yaml). The run stops when all three are met.
name: fastdepth-multi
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
  backend: onnxruntime
  device: cpu
  threads: 2
  targets:
    - {name: tx2, oracle: lut, table: latency_tables/tx2-gpu-estimated.csv, budget: 0.6}
    - {name: cpu, oracle: lut, table: latency_tables/fastdepth-ort-cpu-2t.csv, budget: 0.5}
    - {name: macs, oracle: macs, budget: "0.45 GMACs"}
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
