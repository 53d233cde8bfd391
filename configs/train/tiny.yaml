# The tiny model on small images: what tests and the demo train on a CPU in seconds.
# For real camera images (1024x512 and up) on a CPU use `cpu` (configs/train/cpu.yaml):
# this config's 32x32 scale would shrink them 32x (training warns about it).
model: segmenter_tiny
epochs: 4
batch_size: 8
accumulate: 1
optimizer:
  lr: 0.05
  momentum: 0.9
  weight_decay: 0.0
schedule:
  power: 0.9
  min_lr: 1.0e-4
augment:
  scale: [32, 32]
  ratio_range: [0.75, 1.5]
  crop: [32, 32]
  crop_prob: 0.5
  flip_prob: 0.5
loss:
  class_weights: median_frequency
validation:
  threshold: 0.5
  scale: null
in_biome_val_fraction: 0.2
workers: 0
cache_mb: 256
seed: 0
device: auto
amp: auto
