# The demo's recipe (`fewshot demo`): sized for a 2-core CPU, on small synthetic images.
# Epochs, scale and crop are set by the demo from its options. Of the minority-class
# options (docs/training.md, "Recipe options for minority classes") crop re-sampling and
# the in-biome share are on; rare-class sampling is off: at lr 0.05 over 40 epochs it made
# the zero-shot run diverge. The in-biome share (40 % of a few-shot run's draws are its
# shots) raised the 25-shot mIoU on both seeds measured, by 8 points on one (docs/training.md).
model: segmenter_tiny
epochs: 40
batch_size: 8
accumulate: 1
optimizer:
  lr: 0.05
  momentum: 0.9
  weight_decay: 0.0
  # Gradient clipping (mmengine's clip_grad max_norm): without it a few-shot run on 4
  # shots at lr 0.05 diverged in its first epoch (train loss 1.6 and rising, every pixel
  # below the 0.5 rule), measured on the frame-selection experiment's budget of 5.
  clip_grad_norm: 1.0
schedule:
  power: 0.9
  min_lr: 1.0e-4
augment:
  scale: [160, 120]
  ratio_range: [0.75, 1.5]
  crop: [96, 96]
  crop_prob: 1.0
  flip_prob: 0.5
  cat_max_ratio: 0.75
sampling:
  mode: uniform
  temperature: 0.1       # used with mode: rare_class
  in_biome_share: 0.4    # few-shot runs: 40 % of each epoch's draws are the in-biome shots
loss:
  class_weights: median_frequency
  # Divided by the labelled pixels' number (mmseg <= 1.1), as the demo's results
  # (docs/results) were measured before issue 28; the paper config divides by their weights.
  normalise_by: labelled_pixels
  # The Lovász-softmax term (mmseg's LovaszLoss beside the cross-entropy, weight 1 as mmseg's
  # default loss_weight): the median-frequency weights alone over-predict the rare classes.
  # Retraining the 25 picked shots of `fewshot demo --seed 0/1/2` with it (the same zero-shot
  # models) gave mIoU +1.2/+1.7/+1.7 and obstacle IoU +0.7/+3.4/+0.5 (docs/training.md).
  lovasz_weight: 1.0
validation:
  threshold: 0.5
  # The demo sets it to --model-scale (2) times --size: 320x240 (docs/training.md,
  # "Inference size"); null here: the images as stored, for other uses of this recipe.
  scale: null
  # Every 5th epoch and the last (mmengine's val_interval): at 320x240 validating the
  # zero-shot run's 36 images after each of its 40 epochs took about 30 s of a 6-minute
  # demo; the zero-shot run's best checkpoint is chosen among 8 validations instead of 40.
  # A few-shot run hands on its last checkpoint, so its validation is only a record.
  interval: 5
in_biome_val_fraction: 0.2
workers: 0
cache_mb: 256
seed: 0
device: auto
amp: auto
