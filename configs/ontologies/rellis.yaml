# RELLIS-3D (Jiang et al. 2021) raw ontology: `id` is the value in the 8-bit
# pylon_camera_node_label_id PNGs (and the LiDAR .label files), `color` the RGB of the
# release's pylon_camera_node_label_color PNGs.
name: rellis
description: RELLIS-3D raw label ontology
classes:
  - {id: 0,  name: void,       color: [0, 0, 0]}
  - {id: 1,  name: dirt,       color: [108, 64, 20]}
  - {id: 3,  name: grass,      color: [0, 102, 0]}
  - {id: 4,  name: tree,       color: [0, 255, 0]}
  - {id: 5,  name: pole,       color: [0, 153, 153]}
  - {id: 6,  name: water,      color: [0, 128, 255]}
  - {id: 7,  name: sky,        color: [0, 0, 255], map: false}   # no LiDAR return
  - {id: 8,  name: vehicle,    color: [255, 255, 0]}
  - {id: 9,  name: object,     color: [255, 0, 127]}
  - {id: 10, name: asphalt,    color: [64, 64, 64]}
  - {id: 12, name: building,   color: [255, 0, 0]}
  - {id: 15, name: log,        color: [102, 0, 0]}
  - {id: 17, name: person,     color: [204, 153, 255]}
  - {id: 18, name: fence,      color: [102, 0, 204]}
  - {id: 19, name: bush,       color: [255, 153, 204]}
  - {id: 23, name: concrete,   color: [170, 170, 170]}
  - {id: 27, name: barrier,    color: [41, 121, 255]}
  # 29, 30, 32 are defined by the release's ontology file but not known to occur in its
  # labels; their colours here are placeholders chosen to be distinct from every other
  # entry (only colour-matched RGB labels would depend on them).
  - {id: 29, name: uphill,     color: [101, 31, 255]}
  - {id: 30, name: downhill,   color: [137, 149, 9]}
  - {id: 31, name: puddle,     color: [134, 255, 239]}
  - {id: 32, name: deep_water, color: [0, 64, 128]}
  - {id: 33, name: mud,        color: [99, 66, 34]}
  - {id: 34, name: rubble,     color: [110, 22, 138]}
