# The paper's full labelling ontology (10 classes); remapped to offroad6 for evaluation by
# configs/remaps/ours10.yaml. The list order is the value written in label PNGs.
name: ours10
description: Full labelling ontology of the paper (10 classes)
ignore_index: 255
classes:
  - {name: ground,          color: [150, 110, 60], surface: true}
  - {name: trail,           color: [200, 170, 120], surface: true}
  - {name: grass,           color: [120, 220, 60]}
  - {name: dry_vegetation,  color: [190, 170, 60]}
  - {name: lush_vegetation, color: [20, 100, 20]}
  - {name: trunk,           color: [100, 60, 30]}
  - {name: log,             color: [160, 80, 40]}
  - {name: obstacle,        color: [230, 30, 30]}   # rocks and other obstacles
  - {name: water,           color: [30, 110, 255], surface: true}
  - {name: sky,             color: [150, 200, 255], map: false}   # no LiDAR return
