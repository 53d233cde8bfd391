# RELLIS-3D (Jiang et al. 2021) point-label ontology: `id` is the value in the low 16 bits of
# each uint32 of os1_cloud_node_semantickitti_label_id/<frame>.label. These are the 20 ids
# the release's LiDAR labels use, as its SemanticKITTI-style config lists them
# (benchmarks/SalsaNext/train/tasks/semantic/config/labels/rellis.yaml); the image ontology
# `rellis` has the same ids plus three the LiDAR labels never hold (29 uphill, 30 downhill,
# 32 deep water). Colours: the release's label colours, RGB (that config's `color_map` says
# "bgr" but holds the same RGB values as the image ontology).
name: rellis_lidar
description: RELLIS-3D LiDAR point-label ontology (20 ids, 0 void unlabelled)
# 0 void marks unlabelled points: unlabelled through every remap.
unlabelled_id: 0
classes:
  - {id: 0,  name: void,     color: [0, 0, 0]}
  - {id: 1,  name: dirt,     color: [108, 64, 20]}
  - {id: 3,  name: grass,    color: [0, 102, 0]}
  - {id: 4,  name: tree,     color: [0, 255, 0]}
  - {id: 5,  name: pole,     color: [0, 153, 153]}
  - {id: 6,  name: water,    color: [0, 128, 255]}
  - {id: 7,  name: sky,      color: [0, 0, 255], map: false}
  - {id: 8,  name: vehicle,  color: [255, 255, 0]}
  - {id: 9,  name: object,   color: [255, 0, 127]}
  - {id: 10, name: asphalt,  color: [64, 64, 64]}
  - {id: 12, name: building, color: [255, 0, 0]}
  - {id: 15, name: log,      color: [102, 0, 0]}
  - {id: 17, name: person,   color: [204, 153, 255]}
  - {id: 18, name: fence,    color: [102, 0, 204]}
  - {id: 19, name: bush,     color: [255, 153, 204]}
  - {id: 23, name: concrete, color: [170, 170, 170]}
  - {id: 27, name: barrier,  color: [41, 121, 255]}
  - {id: 31, name: puddle,   color: [134, 255, 239]}
  - {id: 33, name: mud,      color: [99, 66, 34]}
  - {id: 34, name: rubble,   color: [110, 22, 138]}
