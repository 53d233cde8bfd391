# SemanticKITTI raw ids -> the 19 benchmark classes: semantic-kitti-api's `learning_map`
# (config/semantic-kitti.yaml, MIT licence), row by learning class. Moving classes join their
# static class; the map's learning id 0 (unlabeled) is the `ignore` row.
name: semantic_kitti_learning
source: semantic_kitti
target: semantic_kitti_learning
dataset_source: semantic_kitti
licence: CC BY-NC-SA (Behley et al. 2019, as KITTI; non-commercial)
mapping:
  car: [car, moving-car]
  bicycle: [bicycle]
  motorcycle: [motorcycle]
  truck: [truck, moving-truck]
  other-vehicle: [bus, on-rails, other-vehicle, moving-on-rails, moving-bus, moving-other-vehicle]
  person: [person, moving-person]
  bicyclist: [bicyclist, moving-bicyclist]
  motorcyclist: [motorcyclist, moving-motorcyclist]
  road: [road, lane-marking]
  parking: [parking]
  sidewalk: [sidewalk]
  other-ground: [other-ground]
  building: [building]
  fence: [fence]
  vegetation: [vegetation]
  trunk: [trunk]
  terrain: [terrain]
  pole: [pole]
  traffic-sign: [traffic-sign]
  # learning id 0: "outlier", "other-structure" and "other-object" are mapped to
  # "unlabeled" there (indistinguishable in a single scan, or labelled inconsistently);
  # unlabeled itself is the ontology's unlabelled id and needs no row.
  ignore: [outlier, other-structure, other-object]
