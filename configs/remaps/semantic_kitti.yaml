# SemanticKITTI raw point-label ids -> offroad6, the paper's classes, for scoring maps with
# `fewshot map-eval --truth lidar-labels` on a SemanticKITTI sequence (configs/mapping/
# kitti.yaml names it). Every raw id is in a row; moving classes go where their static class
# goes (as the benchmark's learning map merges them). SemanticKITTI has no water and no sky
# (the LiDAR has no sky returns), so those two classes get no points.
name: semantic_kitti
source: semantic_kitti
target: offroad6
dataset_source: semantic_kitti
licence: CC BY-NC-SA (Behley et al. 2019, as KITTI; non-commercial)
mapping:
  # Drivable, non-vegetated surfaces are offroad6's ground: road (and its lane markings),
  # parking, sidewalk, and other-ground (ground that is none of road, parking, sidewalk and
  # terrain: traffic islands, paved yards).
  ground: [road, lane-marking, parking, sidewalk, other-ground]
  # terrain is SemanticKITTI's grass and other low, horizontally spreading vegetation (and
  # the soil between it): the traversable low vegetation that offroad6 calls grass.
  grass: [terrain]
  # vegetation (bushes, hedges, tree crowns) and trunk: both not traversable, and offroad6's
  # vegetation holds trunks (ours10's trunk maps there too).
  vegetation: [vegetation, trunk]
  # Everything a vehicle must not drive into: vehicles and people, still or moving, built
  # structures (building, fence, other-structure: walls, bridges, guard rails), poles, signs
  # and other objects (bins, benches). other-structure and other-object are "unlabeled" in
  # the benchmark's learning map (inconsistent between scans); as hazards they still count.
  obstacle:
    - car
    - bicycle
    - bus
    - motorcycle
    - on-rails
    - truck
    - other-vehicle
    - person
    - bicyclist
    - motorcyclist
    - building
    - fence
    - other-structure
    - pole
    - traffic-sign
    - other-object
    - moving-car
    - moving-bicyclist
    - moving-person
    - moving-motorcyclist
    - moving-on-rails
    - moving-bus
    - moving-truck
    - moving-other-vehicle
  # outlier: returns from nothing (reflections, noise), of no class. unlabeled (id 0) is the
  # ontology's unlabelled id and needs no row.
  ignore: [outlier]
