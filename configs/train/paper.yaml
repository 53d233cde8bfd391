# Training of the paper's appendix (docs/training.md): Segmenter ViT-S/16 fine-tuned with
# SGD, batch 16, 110 epochs, polynomial decay per iteration.
model: segmenter_vit_s16
epochs: 110
batch_size: 16          # effective batch: micro-batch x accumulate x processes
accumulate: 1           # gradient accumulation (e.g. 4 to reach 16 with 4 per step)
optimizer:
  lr: 0.001
  momentum: 0.9
  weight_decay: 0.0
schedule:               # mmengine's PolyLR per iteration: the first at lr, the last at min_lr
  power: 0.9
  min_lr: 1.0e-5
augment:
  scale: [1440, 900]    # (width, height) the image is rescaled to fit, keeping its aspect
  ratio_range: [0.5, 2.0]
  crop: [512, 512]      # (width, height)
  crop_prob: 0.5
  flip_prob: 0.5
loss:
  class_weights: median_frequency   # or none, or a list / a {class: weight} mapping
  # sum w[y] CE / sum w[y] over the labelled pixels: the class-weighted mean of torch and of
  # mmseg >= 1.2 (avg_non_ignore=True), which the paper trained with (docs/training.md, "Same
  # as mmseg"); labelled_pixels divides by their number (mmseg <= 1.1), all_pixels by every
  # pixel (mmseg's avg_non_ignore=False: the loss then shrinks with sparser labels)
  normalise_by: class_weights
  lovasz_weight: 0.0    # > 0 adds this multiple of the Lovász-softmax loss (mmseg's LovaszLoss)
validation:
  threshold: 0.5
  scale: null           # (width, height) to resize validation images to; null = as stored
  interval: 1           # validate every N-th epoch and the last (mmengine's val_interval)
in_biome_val_fraction: 0.2
workers: auto           # DataLoader workers; auto = the cores the step leaves free
cache_mb: 1024          # decoded training samples kept in memory, per process
seed: 0
device: auto            # auto = cuda, then mps, then cpu
amp: auto               # mixed precision on CUDA
