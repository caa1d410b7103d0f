# A U-Net (concatenative skips, residual blocks in the encoder) pruned with NetAdapt for semantic segmentation
# of the synthetic scenes' class maps, under this CPU's ONNX Runtime latency table, to half its latency, on the
# flagship's schedule (experiments/fastdepth.yaml): the shipped reference U-Net (experiments/references/unet-seg.pt,
# recipe beside it), 128x128, reductions of 2.5% of the initial latency decaying by 0.96, screening every proposal
# and fine-tuning the best 3 (with the recovery-aware screen and one exploration slot), a long-term fine-tune.
# Hours on a 2-core CPU; experiments/unet-seg-quick.yaml is the ten-minute version.
name: unet-seg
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
  val_samples: 100
  test_samples: 1000
task:
  name: segmentation
  metric: miou
resource:
  oracle: lut
  table: latency_tables/unet-seg-ort-cpu-2t.csv
  backend: onnxruntime
  device: cpu
  threads: 2
  budget: 0.5
netadapt:
  granularity: 8
  min_channels: 8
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
    steps: 1500
    batch_size: 8
    optimizer: adamw
    lr: 0.0003
    weight_decay: 0.0001
    schedule: cosine
    warmup_steps: 100
    distill: 1.0
  uniform_baseline: [0.9, 0.8, 0.7, 0.6]
