# RELLIS-3D raw ids -> offroad6, after the paper's class-remapping table (docs/formats.md,
# "Ontologies and remaps").
name: rellis
source: rellis
target: offroad6
dataset_source: rellis3d
licence: CC BY-NC-SA 3.0 (Jiang et al. 2021; non-commercial)
biome: rellis
mapping:
  ground: [asphalt, mud, concrete]
  grass: [grass]
  vegetation: [tree, bush]
  # "container" in the paper's table is RELLIS-3D's id 9, named "object" in its ontology.
  obstacle: [log, object, vehicle, pole, barrier, rubble, fence, person, building]
  water: [water, puddle]
  sky: [sky]
  # Left out of the paper's table. dirt is ambiguous in RELLIS-3D (labelled on trails and
  # on bare hill sides alike), uphill / downhill are slopes rather than materials, and deep
  # water is defined but not known to occur: all ignored rather than guessed.
  ignore: [void, dirt, uphill, downhill, deep_water]
layout:
  kind: paired_files
  # Matches the release (Rellis-3D/<seq>/...) and the 4-frame example alike.
  label_glob: "**/pylon_camera_node_label_id/*.png"
  image: "{label_dir}/../pylon_camera_node/{stem}.jpg"
  id: "{stem}"                        # frameNNNNNN-<stamp>: unique across sequences
protocols:
  # The paper's RELLIS test set: 101 randomly sampled images resized to 960x600. The paper
  # does not publish its seed; 0 is this project's fixed choice.
  paper-test: {sample: 101, seed: 0, resize: [960, 600], split: test}
