# A mid-sized FastDepth run for side-by-side comparisons of the search's settings in one sitting: the flagship
# (experiments/fastdepth.yaml) with its levers, on a shorter path. The shipped reference network, 224x224, the CPU
# latency-table oracle, budget 75% of the initial latency in steps of 5%, screening to the best 3 proposals,
# 20-step distilled short-term fine-tunes, a 300-step long-term fine-tune. The plain search for comparison:
#   --set netadapt.top_k=null --set netadapt.short_term.distill=0
name: fastdepth-mid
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
  table: latency_tables/fastdepth-ort-cpu-2t.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.75
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.05
  decay: 0.96
  max_iterations: 10
  selection: accuracy
  top_k: 3
  bn_batches: 4
  short_term:
    steps: 20
    batch_size: 8
    optimizer: adamw
    lr: 0.0001
    schedule: constant
    distill: 1.0
  long_term:
    steps: 300
    batch_size: 8
    optimizer: adamw
    lr: 0.0003
    schedule: cosine
    warmup_steps: 30
    distill: 1.0
  uniform_baseline: [0.9, 0.8, 0.7]
