# The FastDepth reference trained on: the shipped 6000-step reference (experiments/references/fastdepth.pt,
# recipe in fastdepth.yaml beside it) given 18,000 more steps, AdamW at 3e-4 with a cosine schedule and 100 warm-up
# steps, batch 8, over 200,000 distinct synthetic scenes (the first 50,000 are the ones the shipped reference saw):
# 24,000 steps in all. Scored on the val and test splits every 1000 steps (learning_curve.csv) with a state to
# resume from. Reproduce with
#   netadapt train experiments/references/fastdepth-24k.yaml --out runs/reference-fastdepth-24k   (add --resume after a stop)
name: reference-fastdepth-24k
seed: 1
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
  train_samples: 200000
  val_samples: 200
  test_samples: 1000
task:
  name: depth
  metric: delta1
pretrain:
  steps: 18000
  batch_size: 8
  optimizer: adamw
  lr: 0.0003
  weight_decay: 0.0001
  schedule: cosine
  warmup_steps: 100
  eval_every: 1000
