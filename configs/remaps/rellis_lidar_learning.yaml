# RELLIS-3D LiDAR ids -> the 14 benchmark classes: the `learning_map` of the release's
# SemanticKITTI-style config (benchmarks/SalsaNext/.../labels/rellis.yaml), row by class.
name: rellis_lidar_learning
source: rellis_lidar
target: rellis_lidar_learning
dataset_source: rellis3d
licence: CC BY-NC-SA 3.0 (Jiang et al. 2021; non-commercial)
mapping:
  grass: [grass]
  tree: [tree]
  pole: [pole]
  water: [water]
  vehicle: [vehicle]
  log: [log]
  person: [person]
  fence: [fence]
  bush: [bush]
  concrete: [concrete]
  barrier: [barrier]
  puddle: [puddle]
  mud: [mud]
  rubble: [rubble]
  # learning id 0 there: too rare in the LiDAR labels (object, asphalt, building), never
  # hit (sky) or ambiguous (dirt). void is the ontology's unlabelled id and needs no row.
  ignore: [dirt, sky, object, asphalt, building]
