# FastDepth (Wofk et al., ICRA 2019) pruned with NetAdapt for this machine's CPU under ONNX Runtime, on the
# paper's schedule: MobileNet encoder, depthwise NNConv5 decoder, additive skips, 224x224, the shipped 24,000-step
# reference network (experiments/references/fastdepth-24k.pt, recipe beside it), the CPU latency-table oracle,
# budget half the initial latency, reductions of 2.5% of it decaying by 0.96 per iteration, then a long-term
# fine-tune. No group is cut below 35% of its reference width (min_keep): the plain search's deepest cuts lost
# most (docs/flagship.md).
# What makes it fit two hours on a 2-core CPU (docs/flagship.md): each iteration screens every proposal after
# BatchNorm re-estimation and fine-tunes the best 3 for 20 steps, distilling from the parent network. The screen
# is corrected by what fine-tuning recovered for the same group before (screen_recovery), and one more proposal
# per iteration goes to a group never fine-tuned yet (explore): docs/flagship.md measures why. The table proposes
# every step; when it says the budget is met, this machine times the network paired with the reference and the
# run prunes on until the measured share is within it (confirm: stop). The long-term fine-tune is 6,000 steps on
# the ground truth alone, where the pruned network recovers the reference's delta1 (docs/flagship.md).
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
  table: latency_tables/fastdepth-ort-cpu-2t.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.5
  confirm: stop
netadapt:
  granularity: 8
  min_channels: 8
  min_keep: 0.35
  initial_reduction: 0.025
  decay: 0.96
  max_iterations: 60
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
    steps: 6000
    batch_size: 8
    optimizer: adamw
    lr: 0.0003
    weight_decay: 0.0001
    schedule: cosine
    warmup_steps: 100
    distill: 0.0
  uniform_baseline: [0.9, 0.8, 0.7, 0.6]
