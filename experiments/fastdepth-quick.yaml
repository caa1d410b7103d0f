# FastDepth pruned with NetAdapt end to end in a few minutes on a 2-core CPU: the flagship's pipeline
# (experiments/fastdepth.yaml) on fewer, larger steps. The shipped reference network, 224x224, the CPU
# latency-table oracle, budget 55% of the initial latency in steps of 8% (decaying by 0.96), no iteration taking
# more than a third of a group's channels (a step no group can make within that is halved), one more proposal
# per iteration that spreads the step over every group, screening to the best 2 proposals, 5-step distilled
# short-term fine-tunes, a 200-step long-term fine-tune; the end-to-end timing of reference and result takes 200
# interleaved calls each, as this shared machine is noisy.
name: fastdepth-quick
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
  table: auto  # a table of this machine, built on first use and cached (docs/latency.md)
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.55
  repeats: 200
  table_repeats: 60  # a table's calls per signature: as repeatable as 200, 30% sooner (docs/latency.md)
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.08
  decay: 0.96
  max_iterations: 25  # the budget is met after 11-13 (docs/studies/quick-levers.md)
  max_cut: 0.33  # docs/studies/quick-levers.md: without the spread step, larger cuts fall below uniform scaling
  spread: true  # the step spread over every group, beside the per-group proposals (docs/netadapt.md)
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
  uniform_baseline: [0.9, 0.8, 0.7, 0.65, 0.6]  # the trajectory's uniform curve, down past the budget
  compare_uniform: true  # uniform scaling at the final's latency, as many fine-tune steps in all: which to ship
