# The 14 classes the RELLIS-3D LiDAR benchmark learns (its SemanticKITTI-style config,
# benchmarks/SalsaNext/train/tasks/semantic/config/labels/rellis.yaml: `learning_map` and
# `learning_map_inv`), `id` = the learning id. Learning id 0 (void, and the classes mapped
# there) is ignored: the ontology's unlabelled id, not a class. (That file's
# `learning_ignore` comments name other classes than its learning map; the map is followed.)
name: rellis_lidar_learning
description: RELLIS-3D LiDAR benchmark classes (14; learning id 0 ignored)
unlabelled_id: 0
classes:
  - {id: 1,  name: grass,    color: [0, 102, 0]}
  - {id: 2,  name: tree,     color: [0, 255, 0]}
  - {id: 3,  name: pole,     color: [0, 153, 153]}
  - {id: 4,  name: water,    color: [0, 128, 255]}
  - {id: 5,  name: vehicle,  color: [255, 255, 0]}
  - {id: 6,  name: log,      color: [102, 0, 0]}
  - {id: 7,  name: person,   color: [204, 153, 255]}
  - {id: 8,  name: fence,    color: [102, 0, 204]}
  - {id: 9,  name: bush,     color: [255, 153, 204]}
  - {id: 10, name: concrete, color: [170, 170, 170]}
  - {id: 11, name: barrier,  color: [41, 121, 255]}
  - {id: 12, name: puddle,   color: [134, 255, 239]}
  - {id: 13, name: mud,      color: [99, 66, 34]}
  - {id: 14, name: rubble,   color: [110, 22, 138]}
