# YCOR (Yamaha-CMU Off-Road) palette indices -> offroad6, after the paper's class-remapping
# table (docs/formats.md, "Ontologies and remaps"). Every source class appears in exactly one
# row; a raw value in no row stops `fewshot remap` with an error naming the file and the values.
name: yamaha
source: yamaha        # configs/ontologies/yamaha.yaml
target: offroad6      # configs/ontologies/offroad6.yaml
dataset_source: yamaha
licence: CC BY 4.0 (Maturana et al., FSR 2017)
biome: ycor           # default biome column; override with --biome
mapping:
  ground: [smooth_trail, rough_trail]
  grass: [traversable_grass, non_traversable_low_vegetation]
  # The paper puts YCOR's "non-traversable low vegetation" with grass, not vegetation: at
  # the heights YCOR labels it, it is driven over like grass.
  vegetation: [high_vegetation]
  obstacle: [obstacle]
  water: [puddle]
  sky: [sky]
  # Left out of the paper's table: void is the ego-vehicle hood, never a scene class.
  ignore: [void]
layout:
  kind: paired_files
  label_glob: "*/iid*/labels.png"     # {train,valid}/iidNNNNNN/labels.png
  image: "{label_dir}/rgb.jpg"
  id: "{parts[0]}_{parts[1]}"         # iid numbers are only unique within a split folder
  split_key: "{parts[0]}"
  splits: {train: train, valid: test} # the paper tests on YCOR's valid folder
protocols:
  # The paper's Yamaha test set: the 145 valid samples with the bottom 32 rows (the hood
  # region) cropped, giving 1024x512.
  paper-test: {keep_splits: [test], crop_bottom: 32}
