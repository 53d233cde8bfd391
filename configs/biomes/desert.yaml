# A generic desert (not one of the paper's biomes): sand, sparse shrubs, a few rocks and puddles.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: desert
appearance:
  ground:          {colour: [205, 170, 125], contrast: 0.12, frequency: 0.6, tint: [10, 5, -10]}
  trail:           {colour: [225, 200, 160], contrast: 0.08, frequency: 1.5, tint: [0, 0, 0]}
  grass:           {colour: [170, 160, 90], contrast: 0.25, frequency: 3.0, tint: [15, 10, -5]}
  dry_vegetation:  {colour: [140, 125, 75], contrast: 0.3, frequency: 2.5, tint: [20, 10, 0]}
  lush_vegetation: {colour: [95, 115, 60], contrast: 0.3, frequency: 2.5, tint: [0, 0, 0]}
  trunk:           {colour: [110, 85, 60], contrast: 0.2, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [150, 120, 90], contrast: 0.2, frequency: 2.0, tint: [0, 0, 0]}
  obstacle:        {colour: [165, 95, 65], contrast: 0.25, frequency: 1.2, tint: [-15, -10, -5]}
  water:           {colour: [85, 115, 130], contrast: 0.1, frequency: 0.4, tint: [0, 0, 0]}
bushes: 1.2
trees: 0.05
rocks: 1.0
logs: 0.03
puddles: 0.5
grass_cover: 0.15
lush_share: 0.1
relief: 2.5
trail_width: 3.5
bush_size: [0.4, 1.0]
tree_height: [3.5, 6.0]
sky_zenith: [110, 160, 230]
sky_horizon: [225, 220, 210]
haze: 160.0
sun_elevation: 65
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
