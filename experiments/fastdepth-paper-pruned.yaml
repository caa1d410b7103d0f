# The published pruned FastDepth (paper: 1.34 M weights, 0.37 G MACs), widths recovered from the authors'
# TVM tuning logs: encoder blocks 0-13, then decoder blocks 1-5.
name: fastdepth-paper-pruned
seed: 0
input_size: [224, 224]
model:
  name: fastdepth
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
  widths: [16, 56, 88, 120, 144, 256, 408, 376, 272, 288, 296, 328, 480, 512, 200, 256, 120, 56, 16]
data:
  name: synthetic
resource:
  oracle: macs
