# FastDepth (Wofk et al., ICRA 2019): MobileNet encoder, depthwise NNConv5 decoder, additive skips, 224x224.
name: fastdepth
seed: 0
input_size: [224, 224]
model:
  name: fastdepth
  encoder: mobilenet
  decoder: nnconv5
  depthwise: true
  skip: add
data:
  name: synthetic
resource:
  oracle: macs
  budget: 0.5
