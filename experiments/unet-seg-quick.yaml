# A U-Net pruned for semantic segmentation of the synthetic scenes' class maps (floor, wall, ceiling, box,
# cylinder, sphere) under this CPU's latency table, end to end in about ten minutes on a 2-core CPU.
# The same engine as FastDepth; only the model, the task and the table differ.
name: unet-seg-quick
seed: 0
device: auto
input_size: [96, 96]
model:
  name: unet
  base_width: 16
  num_classes: 6
data:
  name: synthetic
  train_samples: 400
  val_samples: 48
  test_samples: 64
task:
  name: segmentation
  metric: miou
resource:
  oracle: lut
  table: latency_tables/unet-seg-quick-ort-cpu-2t.csv
  threads: 2
  budget: 0.6
pretrain:
  steps: 900
  batch_size: 8
  lr: 0.02
netadapt:
  initial_reduction: 0.1
  decay: 0.96
  max_iterations: 8
  top_k: 4
  short_term:
    steps: 10
    lr: 0.002
  long_term:
    steps: 100
    lr: 0.005
  uniform_baseline: [0.9, 0.8, 0.7]
