# A U-Net (concatenative skips, residual blocks in the encoder) pruned with NetAdapt for semantic segmentation
# of the synthetic scenes' class maps, under this CPU's ONNX Runtime latency table, to half its latency.
# Hours on a 2-core CPU; experiments/unet-seg-quick.yaml is the ten-minute version.
name: unet-seg
seed: 0
device: auto
input_size: [128, 128]
model:
  name: unet
  base_width: 32
  num_classes: 6
data:
  name: synthetic
  train_samples: 2000
  val_samples: 100
  test_samples: 200
task:
  name: segmentation
  metric: miou
resource:
  oracle: lut
  table: latency_tables/unet-seg-ort-cpu-2t.csv
  threads: 2
  budget: 0.5
pretrain:
  steps: 6000
  batch_size: 8
  lr: 0.02
netadapt:
  initial_reduction: 0.05
  decay: 0.96
  max_iterations: 30
  top_k: 6
  short_term:
    steps: 100
    lr: 0.002
  long_term:
    steps: 2000
    lr: 0.005
  uniform_baseline: [0.9, 0.8, 0.7, 0.6]
