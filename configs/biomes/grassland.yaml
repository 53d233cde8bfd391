# A generic green grassland (not one of the paper's biomes): grass, shrubs, some trees, puddles.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: grassland
appearance:
  ground:          {colour: [140, 110, 70], contrast: 0.15, frequency: 0.8, tint: [0, 0, 0]}
  trail:           {colour: [175, 150, 110], contrast: 0.1, frequency: 1.5, tint: [0, 0, 0]}
  grass:           {colour: [110, 165, 60], contrast: 0.25, frequency: 2.0, tint: [20, 10, 0]}
  dry_vegetation:  {colour: [160, 145, 70], contrast: 0.3, frequency: 2.5, tint: [0, 0, 0]}
  lush_vegetation: {colour: [55, 110, 40], contrast: 0.3, frequency: 2.0, tint: [0, 0, 0]}
  trunk:           {colour: [90, 65, 45], contrast: 0.2, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [120, 90, 60], contrast: 0.2, frequency: 2.0, tint: [0, 0, 0]}
  obstacle:        {colour: [135, 135, 130], contrast: 0.25, frequency: 1.2, tint: [0, 0, 0]}
  water:           {colour: [70, 100, 130], contrast: 0.1, frequency: 0.4, tint: [0, 0, 0]}
bushes: 0.8
trees: 0.15
rocks: 0.4
logs: 0.05
puddles: 1.0
grass_cover: 0.75
lush_share: 0.7
relief: 1.5
trail_width: 3.0
bush_size: [0.5, 1.3]
tree_height: [3.5, 6.0]
sky_zenith: [80, 135, 225]
sky_horizon: [185, 210, 240]
haze: 140.0
sun_elevation: 50.0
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
