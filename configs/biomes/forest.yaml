# A generic forest (not one of the paper's biomes): dense trees and lush undergrowth, logs, puddles.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: forest
appearance:
  ground:          {colour: [95, 75, 50], contrast: 0.2, frequency: 1.0, tint: [-5, 5, 0]}
  trail:           {colour: [135, 110, 80], contrast: 0.12, frequency: 1.5, tint: [0, 0, 0]}
  grass:           {colour: [70, 130, 45], contrast: 0.25, frequency: 2.5, tint: [0, 0, 0]}
  dry_vegetation:  {colour: [125, 105, 55], contrast: 0.3, frequency: 2.5, tint: [0, 0, 0]}
  lush_vegetation: {colour: [35, 85, 35], contrast: 0.35, frequency: 2.0, tint: [-5, 15, 0]}
  trunk:           {colour: [70, 50, 35], contrast: 0.25, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [105, 80, 55], contrast: 0.25, frequency: 2.0, tint: [0, 10, 0]}
  obstacle:        {colour: [115, 115, 110], contrast: 0.25, frequency: 1.2, tint: [-5, 10, -5]}
  water:           {colour: [50, 70, 75], contrast: 0.12, frequency: 0.4, tint: [0, 0, 0]}
bushes: 1.5
trees: 1.2
rocks: 0.5
logs: 0.4
puddles: 1.5
grass_cover: 0.35
lush_share: 0.9
relief: 1.8
trail_width: 2.6
bush_size: [0.5, 1.3]
tree_height: [4.0, 7.0]
sky_zenith: [120, 150, 190]
sky_horizon: [190, 200, 205]
haze: 70.0
sun_elevation: 40
rock_size: [0.25, 0.9]
fences: 0.0
creeks: 0.0
creek_width: [1.5, 4.0]
flood: 0.0
view_pitch: [6.0, 3.0]
object_jitter: 0.0
light_jitter: 0.0
water_reflect: [0.4, 0.4]
water_mud: 0.0
foliage: 0.0
