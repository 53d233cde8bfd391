# RELLIS-3D LiDAR ids -> offroad6, for `fewshot map-eval --truth lidar-labels` on a
# converted RELLIS-3D sequence (configs/mapping/rellis.yaml names it). The same choices as
# the image remap `rellis` (the paper's class-remapping table) for every id the LiDAR labels
# use: a point and the pixel it projects to get one class.
name: rellis_lidar
source: rellis_lidar
target: offroad6
dataset_source: rellis3d
licence: CC BY-NC-SA 3.0 (Jiang et al. 2021; non-commercial)
mapping:
  ground: [asphalt, mud, concrete]
  grass: [grass]
  vegetation: [tree, bush]
  # "container" in the paper's table is RELLIS-3D's id 9, named "object" in its ontology.
  obstacle: [log, object, vehicle, pole, barrier, rubble, fence, person, building]
  water: [water, puddle]
  # The LiDAR has no sky returns (the release counts none); kept as the image remap has it.
  sky: [sky]
  # dirt is ambiguous in RELLIS-3D (labelled on trails and on bare hill sides alike), as in
  # the image remap. void (id 0) is the ontology's unlabelled id and needs no row.
  ignore: [dirt]
