# FastDepth pruned with NetAdapt to a quarter of the reference's latency on this machine's CPU under ONNX Runtime:
# the flagship's search (experiments/fastdepth.yaml) with the budget at 25% and a slower step decay, from the same
# shipped 24,000-step reference (experiments/references/fastdepth-24k.pt).
# - The flagship's steps of 2.5% decaying by 0.96 sum to at most 62.5% of the initial latency and cannot reach a
#   75% cut; decaying by 0.98 they sum to 125% and reach it after about 45 iterations at their nominal size.
# - The floor per group is 20% of its width (the flagship's 35% leaves no room: uniform scaling at 4x keeps about
#   40% of every group).
# - The table is this machine's (auto, built on first use and cached; docs/latency.md); the stop is measured.
# - The long-term fine-tune is 1,500 steps, not the flagship's 6,000: every network compared at 4x gets the same
#   1,500 (docs/results.md, deep compression), which a 2-core CPU can give a dozen networks in an afternoon.
# Every iteration's checkpoint stays in the run directory; the 3x comparison starts from one of them.
name: fastdepth-4x
seed: 0
device: auto
input_size: [224, 224]
model:
  name: fastdepth
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
  checkpoint: experiments/references/fastdepth-24k.pt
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
  table: auto
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.25
  confirm: stop
  table_repeats: 60
netadapt:
  granularity: 8
  min_channels: 8
  min_keep: 0.2
  initial_reduction: 0.025
  decay: 0.98
  max_iterations: 80
  selection: accuracy
  top_k: 3
  bn_batches: 4
  screen_recovery: true
  explore: 1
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
    distill: 0.0
  uniform_baseline: [0.8, 0.7, 0.6, 0.5, 0.45, 0.4, 0.35]
