name: fastdepth-quick
seed: 2
device: auto
input_size:
- 224
- 224
model:
  name: fastdepth
  widths: null
  checkpoint: experiments/references/fastdepth.pt
  factory: null
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
data:
  name: synthetic
  root: null
  train_samples: 50000
  val_samples: 32
  test_samples: 100
  seed: 0
  cache_dir: null
  workers: 0
resource:
  oracle: lut
  table: benchmarks/results/tables/epyc-auto-20261225T1244.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.55
  warmup: 10
  repeats: 200
  table_repeats: 60
  confidence: 0.9
  min_rounds: 5
  max_rounds: 12
  round_calls: 10
  confirm: false
  targets: []
task:
  name: depth
  metric: delta1
  factory: null
pretrain:
  steps: 600
  batch_size: 8
  optimizer: sgd
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  schedule: cosine
  step_every: 1000
  step_gamma: 0.2
  warmup_steps: 0
  channels_last: true
  max_grad_norm: null
  distill: 0.0
  eval_every: null
netadapt:
  granularity: 8
  min_channels: 8
  min_keep: 0.0
  max_cut: 0.33
  initial_reduction: 0.08
  decay: 0.96
  max_iterations: 25
  selection: accuracy
  top_k: 2
  bn_batches: 2
  reestimate_bn: false
  screen_recovery: false
  explore: 0
  exclude: []
  short_term:
    steps: 5
    batch_size: 8
    optimizer: adamw
    lr: 0.0001
    momentum: 0.9
    weight_decay: 0.0001
    schedule: constant
    step_every: 1000
    step_gamma: 0.2
    warmup_steps: 0
    channels_last: true
    max_grad_norm: null
    distill: 1.0
  long_term:
    steps: 200
    batch_size: 8
    optimizer: adamw
    lr: 0.0003
    momentum: 0.9
    weight_decay: 0.0001
    schedule: cosine
    step_every: 1000
    step_gamma: 0.2
    warmup_steps: 20
    channels_last: true
    max_grad_norm: null
    distill: 1.0
  refine:
    top: 0
    steps: 100
  uniform_baseline:
  - 0.9
  - 0.8
  - 0.7
  - 0.65
  - 0.6
  compare_uniform: true
  spread: true
executor:
  name: sequential
  address: null
  num_cpus: 1
  num_gpus: 0.0
  timeout_s: null
  max_retries: 2
