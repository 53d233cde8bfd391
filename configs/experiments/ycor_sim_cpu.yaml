# Sim-to-real on YCOR, sized for a 2-core CPU: the paper's Table 1 protocol with SYNTHETIC
# out-of-biome data. The tiny Segmenter (configs/models/segmenter_tiny.yaml), trained FROM
# SCRATCH, on 504 synthetic training images of the four paper biomes (`fewshot synth
# dataset`, 126 train images each of mojave, paso_robles, san_diego, chaparral, sparsified
# by `fewshot sparsify` as the paper's labels are) plus 0 / 10 / 25 / 50 sparsified YCOR
# train images (80/20 train/val; 0 = zero-shot on YCOR, validated on the synthetic val
# split), 2 seeds, tested on the paper's YCOR test set (the 145 `valid` images, bottom 32
# rows cropped) at the 0.5 confidence rule. Results: docs/results/ycor_sim_cpu.md.
#
# Same model and recipe as ycor_cpu.yaml (batch 4, lr 0.02, 256x128 rescale, 128x128 crops,
# same flips and ratio range) EXCEPT the length of training: ycor_cpu's 200 epochs over
# 504 + N images would be ~25,000 iterations per run, impossible on this CPU. Here the
# number of ITERATIONS is fixed instead, through the epoch count: 8 epochs of
# ceil((504 + 0.8 N) / 4) = 126-136 iterations, i.e. 1,008 / 1,024 / 1,048 / 1,088
# iterations for N = 0 / 10 / 25 / 50 (ycor_cpu: 400 / 1,000 / 2,000 for N = 10 / 25 / 50,
# so the 25-shot runs of both configs train equally long). Each YCOR image is therefore
# seen 8 times here against 200 times in ycor_cpu: the paper's protocol simply pools the
# out-of-biome and in-biome images.
#
# Prepare the datasets (paths relative to --data-root), then run:
#   fewshot remap yamaha ../shared/datasets/ycor/yamaha_v0 data/ycor_train \
#       --keep-split train --crop-bottom 32
#   fewshot sparsify data/ycor_train data/ycor_train_sparse
#   fewshot remap yamaha ../shared/datasets/ycor/yamaha_v0 data/ycor_test --protocol paper-test
#   for b in mojave paso_robles san_diego chaparral; do
#     fewshot synth dataset data/synth_$b --biome $b --images 180 --size 256x128 --seed 0
#   done                                   # 70/10/20 split: 126 train images per biome
#   fewshot experiment ycor_sim_cpu --data-root . --out runs/ycor_sim_cpu
name: ycor_sim_cpu
train: tiny
set:
  - epochs=8               # fixes ~1,000 iterations per run (see above); ycor_cpu: 200
  - batch_size=4
  - optimizer.lr=0.02
  - augment.scale=[256, 128]
  - augment.ratio_range=[0.75, 1.5]
  - augment.crop=[128, 128]
  - augment.crop_prob=1.0
  - validation.scale=[256, 128]
  - workers=0
datasets:
  synth_mojave: data/synth_mojave/sparse6
  synth_paso_robles: data/synth_paso_robles/sparse6
  synth_san_diego: data/synth_san_diego/sparse6
  synth_chaparral: data/synth_chaparral/sparse6
  ycor_train: data/ycor_train_sparse
  ycor_test: data/ycor_test
settings:
  - name: sim_ycor
    out_of_biome: [synth_mojave, synth_paso_robles, synth_san_diego, synth_chaparral]
    in_biome: ycor_train
    shots: [0, 10, 25, 50]
    test: ycor_test
seeds: [0, 1]
checkpoint: best        # by in-biome val mIoU, as the paper selects (0 shots: synthetic val)
eval:
  threshold: 0.5
  split: test
  mode: whole
  scale: [256, 128]     # inference at the training scale; logits resized to 1024x512
  samples: 4
caption: >-
  Tiny Segmenter trained from scratch on a CPU on 504 synthetic images of the four paper
  biomes plus N sparse YCOR images, ~1,000 iterations per run, inference at 256x128; not
  comparable with the paper's pretrained ViT-S/16.
