# Yamaha-CMU Off-Road dataset (YCOR, Maturana et al. 2017). labels.png is a palette PNG whose
# pixel values are the palette indices below; `id` is that index, `color` the palette entry
# (used to read copies re-saved as RGB by exact colour matching).
name: yamaha
description: Yamaha-CMU Off-Road (YCOR) v0 raw label ontology
classes:
  - {id: 0, name: void,                           color: [255, 255, 255]}  # the ego-vehicle hood
  - {id: 1, name: smooth_trail,                   color: [178, 176, 153]}
  - {id: 2, name: traversable_grass,              color: [128, 255, 0]}
  - {id: 3, name: rough_trail,                    color: [156, 76, 30]}
  - {id: 4, name: puddle,                         color: [255, 0, 128]}
  - {id: 5, name: obstacle,                       color: [255, 0, 0]}
  - {id: 6, name: non_traversable_low_vegetation, color: [0, 160, 0]}
  - {id: 7, name: high_vegetation,                color: [40, 80, 0]}
  - {id: 8, name: sky,                            color: [1, 88, 255], map: false}   # no LiDAR return
