# FastDepth at 224x224 under the CPU latency table, aiming at half the initial latency, sized to fit about an hour
# on a 2-core CPU: a longer-trained reference than fastdepth-mid, smaller steps, 64 val scenes, 20-step short-term
# fine-tunes and a longer long-term fine-tune. The headline comparison in benchmarks/README.md comes from this run.
name: fastdepth-hour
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
  train_samples: 1500
  val_samples: 64
  test_samples: 64
task:
  name: depth
  metric: delta1
resource:
  oracle: lut
  table: latency_tables/fastdepth-ort-cpu-2t.csv
  threads: 2
  budget: 0.5
pretrain:
  steps: 2400
  batch_size: 8
  lr: 0.01
netadapt:
  initial_reduction: 0.06
  decay: 0.96
  max_iterations: 16
  top_k: 4
  short_term:
    steps: 20
    lr: 0.002
  long_term:
    steps: 800
    lr: 0.005
