# The paper's few-shot protocol on YCOR, sized for a 2-core CPU (about 30 minutes): the tiny
# Segmenter (configs/models/segmenter_tiny.yaml) trained FROM SCRATCH (no pretrained weights
# can be downloaded here) on 10 / 25 / 50 sparsified YCOR train images (80/20 train/val),
# 2 seeds, tested on the paper's YCOR test set (the 145 `valid` images, bottom 32 rows
# cropped) at the 0.5 confidence rule. Its numbers show the pipeline, not the paper's model.
#
# Prepare the datasets (paths relative to --data-root), then run:
#   fewshot remap yamaha ../shared/datasets/ycor/yamaha_v0 data/ycor_train \
#       --keep-split train --crop-bottom 32
#   fewshot sparsify data/ycor_train data/ycor_train_sparse
#   fewshot remap yamaha ../shared/datasets/ycor/yamaha_v0 data/ycor_test --protocol paper-test
#   fewshot experiment ycor_cpu --data-root . --out runs/ycor_cpu
name: ycor_cpu
train: tiny
set:
  # 1024x512 images trained at a quarter of their size: 64x32 patches of 8 px would be too
  # slow for this CPU; 128x128 crops of the 256x128 rescale, 2 workers.
  - epochs=200
  - batch_size=4
  - optimizer.lr=0.02
  - augment.scale=[256, 128]
  - augment.ratio_range=[0.75, 1.5]
  - augment.crop=[128, 128]
  - augment.crop_prob=1.0
  - validation.scale=[256, 128]
  - workers=0
datasets:
  ycor_train: data/ycor_train_sparse
  ycor_test: data/ycor_test
settings:
  - name: ycor
    out_of_biome: []
    in_biome: ycor_train
    shots: [10, 25, 50]
    test: ycor_test
seeds: [0, 1]
checkpoint: best        # by in-biome val mIoU, as the paper selects
eval:
  threshold: 0.5
  split: test
  mode: whole
  scale: [256, 128]     # inference at the training scale; logits resized to 1024x512
  samples: 4
caption: >-
  Tiny Segmenter trained from scratch on a CPU (pretrained weights cannot be downloaded
  here), inference at 256x128; not comparable with the paper's pretrained ViT-S/16.
