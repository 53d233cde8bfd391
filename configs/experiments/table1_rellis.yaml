# The paper's Table 1 grid for the RELLIS-3D biome, for a GPU: Segmenter ViT-S/16
# (ImageNet-21k pretrained, configs/train/paper.yaml) on out-of-biome data alone and with
# 10 / 25 / 50 sparse in-biome RELLIS-3D images (80/20 train/val, best by in-biome val
# mIoU), 3 seeds; tested on the paper's RELLIS test set: 101 seeded random images resized
# to 960x600 (labels nearest-neighbour), whole-image inference at the 0.5 confidence rule.
#
# Datasets (paths relative to --data-root):
#   fewshot ingest ... data/ours_offroad6            # your own biomes, remapped to offroad6
#   fewshot remap yamaha <YCOR> data/ycor --crop-bottom 32                   # out-of-biome
#   fewshot remap rellis <RELLIS-3D> data/rellis_train --list <train.lst> --split train
#   fewshot sparsify data/rellis_train data/rellis_train_sparse
#   fewshot remap rellis <RELLIS-3D> data/rellis_test --protocol paper-test
#   fewshot experiment table1_rellis --data-root . --out runs/table1_rellis
name: table1_rellis
train: paper
set: []
datasets:
  ours: data/ours_offroad6
  ycor: data/ycor
  rellis_train: data/rellis_train_sparse
  rellis_test: data/rellis_test
settings:
  - name: ours
    out_of_biome: [ours]
    in_biome: rellis_train
    shots: [0, 10, 25, 50]
    test: rellis_test
  - name: ours_ycor
    out_of_biome: [ours, ycor]
    in_biome: rellis_train
    shots: [0, 10, 25, 50]
    test: rellis_test
seeds: [0, 1, 2]
checkpoint: best
eval:
  threshold: 0.5
  split: test
  mode: whole
  samples: 8
caption: Segmenter ViT-S/16, ImageNet-21k pretrained, paper schedule (110 epochs).
