# The 19 classes SemanticKITTI's benchmark learns and scores (semantic-kitti-api's
# config/semantic-kitti.yaml, MIT licence: `learning_map_inv`), `id` = the learning id.
# Learning id 0 is "unlabeled, and others ignored" (`learning_ignore`): not a class here,
# the ontology's unlabelled id. Colours: those of each class's raw id, as RGB.
# configs/remaps/semantic_kitti_learning.yaml maps the raw ids onto these.
name: semantic_kitti_learning
description: SemanticKITTI single-scan benchmark classes (19; learning id 0 ignored)
unlabelled_id: 0
classes:
  - {id: 1,  name: car,           color: [100, 150, 245]}
  - {id: 2,  name: bicycle,       color: [100, 230, 245]}
  - {id: 3,  name: motorcycle,    color: [30, 60, 150]}
  - {id: 4,  name: truck,         color: [80, 30, 180]}
  - {id: 5,  name: other-vehicle, color: [0, 0, 255]}
  - {id: 6,  name: person,        color: [255, 30, 30]}
  - {id: 7,  name: bicyclist,     color: [255, 40, 200]}
  - {id: 8,  name: motorcyclist,  color: [150, 30, 90]}
  - {id: 9,  name: road,          color: [255, 0, 255]}
  - {id: 10, name: parking,       color: [255, 150, 255]}
  - {id: 11, name: sidewalk,      color: [75, 0, 75]}
  - {id: 12, name: other-ground,  color: [175, 0, 75]}
  - {id: 13, name: building,      color: [255, 200, 0]}
  - {id: 14, name: fence,         color: [255, 120, 50]}
  - {id: 15, name: vegetation,    color: [0, 175, 0]}
  - {id: 16, name: trunk,         color: [135, 60, 0]}
  - {id: 17, name: terrain,       color: [150, 240, 80]}
  - {id: 18, name: pole,          color: [255, 240, 150]}
  - {id: 19, name: traffic-sign,  color: [255, 0, 0]}
