# A U-Net pruned for semantic segmentation of the synthetic scenes' class maps (floor, wall, ceiling, box,
# cylinder, sphere) under this CPU's latency table, end to end in about ten minutes on a 2-core CPU.
# The same engine as FastDepth; only the model, the task and the table differ. It starts from the shipped
# reference U-Net (experiments/references/unet-seg.pt, recipe beside it), 128x128: budget 60% of the initial
# latency in steps of 10% (decaying by 0.96), screening to the best 2 proposals, 10-step distilled short-term
# fine-tunes, a 200-step long-term fine-tune.
name: unet-seg-quick
seed: 0
device: auto
input_size: [128, 128]
model:
  name: unet
  base_width: 32
  num_classes: 6
  checkpoint: experiments/references/unet-seg.pt
data:
  name: synthetic
  train_samples: 50000
  val_samples: 48
  test_samples: 200
task:
  name: segmentation
  metric: miou
resource:
  oracle: lut
  table: latency_tables/unet-seg-ort-cpu-2t.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.6
  repeats: 200
netadapt:
  granularity: 8
  min_channels: 8
  initial_reduction: 0.1
  decay: 0.96
  max_iterations: 8
  selection: accuracy
  top_k: 2
  bn_batches: 2
  short_term:
    steps: 10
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
