# The paper's Table 1 grid for the Yamaha (YCOR) biome, for a GPU: Segmenter ViT-S/16
# (ImageNet-21k pretrained) fine-tuned with the appendix's schedule (configs/train/paper.yaml)
# on out-of-biome data alone and with 10 / 25 / 50 sparse in-biome YCOR images (80/20
# train/val, best checkpoint by in-biome val mIoU), 3 seeds; tested on the 145 YCOR `valid`
# images with the bottom 32 rows cropped, whole-image inference at the 0.5 confidence rule.
#
# Datasets (paths relative to --data-root):
#   fewshot ingest ... data/ours_offroad6            # your own biomes, remapped to offroad6
#   fewshot remap rellis <RELLIS-3D> data/rellis      # out-of-biome
#   fewshot remap yamaha <YCOR> data/ycor_train --keep-split train --crop-bottom 32
#   fewshot sparsify data/ycor_train data/ycor_train_sparse
#   fewshot remap yamaha <YCOR> data/ycor_test --protocol paper-test
#   fewshot experiment table1_yamaha --data-root . --out runs/table1_yamaha
# The encoder weights come from timm (network) or `--set model.pretrained=PATH` in `set`.
name: table1_yamaha
train: paper
set: []
datasets:
  ours: data/ours_offroad6
  rellis: data/rellis
  ycor_train: data/ycor_train_sparse
  ycor_test: data/ycor_test
settings:
  - name: ours
    out_of_biome: [ours]
    in_biome: ycor_train
    shots: [0, 10, 25, 50]
    test: ycor_test
  - name: ours_rellis
    out_of_biome: [ours, rellis]
    in_biome: ycor_train
    shots: [0, 10, 25, 50]
    test: ycor_test
seeds: [0, 1, 2]
checkpoint: best
eval:
  threshold: 0.5
  split: test
  mode: whole
  samples: 8
caption: Segmenter ViT-S/16, ImageNet-21k pretrained, paper schedule (110 epochs).
