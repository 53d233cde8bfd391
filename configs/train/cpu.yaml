# The tiny model on real camera images (YCOR / RELLIS-3D, 1024x512 and up) on a CPU: the
# settings of configs/experiments/ycor_cpu.yaml. Images are trained at a quarter of 1024x512
# (the 256x128 rescale, 128x128 crops): the tiny model's 8 px patches at full size would be
# too slow for a CPU, and the `tiny` config's 32x32 would shrink them 32x (mIoU 11.4 vs 32.9
# on YCOR). Pretrained weights are off (`model.pretrained=PATH` to use some).
model: segmenter_tiny
epochs: 200
batch_size: 4
accumulate: 1
optimizer:
  lr: 0.02
  momentum: 0.9
  weight_decay: 0.0
schedule:
  power: 0.9
  min_lr: 1.0e-4
augment:
  scale: [256, 128]
  ratio_range: [0.75, 1.5]
  crop: [128, 128]
  crop_prob: 1.0
  flip_prob: 0.5
loss:
  class_weights: median_frequency
  # Divided by the labelled pixels' number (mmseg <= 1.1), as the ycor_cpu results were
  # measured before issue 28; the paper config divides by their weights (mmseg >= 1.2).
  normalise_by: labelled_pixels
validation:
  threshold: 0.5
  scale: [256, 128]
in_biome_val_fraction: 0.2
workers: 0
cache_mb: 256
seed: 0
device: auto
amp: auto
