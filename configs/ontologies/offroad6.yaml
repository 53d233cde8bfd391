# The evaluation ontology of Atha et al. (the paper's 6 classes). The list order is the value
# written in label PNGs; 255 is "unlabelled / ignore" everywhere (docs/formats.md,
# "Ontologies and remaps"). `map: false` marks a class a semantic voxel map cannot hold;
# `surface: true` a class that lies on the terrain, which a LiDAR return standing well above
# the terrain cannot be (docs/mapping.md, "Surface classes"). Grass is not one: tall grass
# stands a metre high.
name: offroad6
description: Off-road evaluation ontology of the paper (6 classes)
ignore_index: 255
classes:
  - {name: ground,     color: [150, 110, 60], surface: true}   # trails, dirt, mud: traversable terrain
  - {name: grass,      color: [120, 220, 60]}   # traversable low vegetation
  - {name: vegetation, color: [20, 100, 20]}    # bushes, trees, trunks: not traversable
  - {name: obstacle,   color: [230, 30, 30]}    # rocks, logs, objects: hazards
  - {name: water,      color: [30, 110, 255], surface: true}   # puddles, creeks
  # No LiDAR return comes from the sky: a voxel map never holds it (`map: false`; a point
  # whose pixel is classed sky is a hit without a class, docs/mapping.md "Fusion").
  - {name: sky,        color: [150, 200, 255], map: false}
