# The paper's few-shot protocol on YCOR, sized for a 2-core CPU (about 30 minutes): the tiny
# Segmenter (configs/models/segmenter_tiny.yaml) trained FROM SCRATCH with configs/train/cpu.yaml
# (no pretrained weights can be downloaded here) on 10 / 25 / 50 sparsified YCOR train images
# (80/20 train/val),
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
train: cpu                # configs/train/cpu.yaml: 256x128 rescale, 128x128 crops, batch 4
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
