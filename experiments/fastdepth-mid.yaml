# A mid-sized FastDepth run for side-by-side comparisons in one sitting (about 20 minutes on a 2-core CPU):
# 224x224, the CPU latency-table oracle, budget 70% of the initial latency, short pretraining, screening.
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
data:
  name: synthetic
  train_samples: 1000
  val_samples: 32
  test_samples: 64
task:
  name: depth
  metric: delta1
resource:
  oracle: lut
  table: latency_tables/fastdepth-ort-cpu-2t.csv
  threads: 2
  budget: 0.7
pretrain:
  steps: 1000
  batch_size: 8
  lr: 0.01
netadapt:
  initial_reduction: 0.1
  decay: 0.96
  max_iterations: 6
  top_k: 6
  short_term:
    steps: 8
    lr: 0.001
  long_term:
    steps: 150
    lr: 0.005
