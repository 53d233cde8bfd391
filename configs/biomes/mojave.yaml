# Mojave desert: open sand and gravel under a big sky, creosote shrubs, many boulders
# (some varnished dark, some as pale as the sand), ranch fences; no grass, no water.
#
# One of the four biomes of the paper's Table 2, tuned so that `fewshot sparsify` labels
# about the paper's share of each class (paper_composition: % of the labelled pixels per
# offroad6 class; docs/synth.md has the measured table). It varies the light between views
# and the colour between objects, and its obstacles and water come in several kinds, so
# that no class is separable by colour alone.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: mojave
paper_composition: {ground: 55.8, grass: 0.0, vegetation: 7.5, obstacle: 8.4, water: 0.0, sky: 28.3}
appearance:
  ground:          {colour: [196, 168, 128], contrast: 0.18, frequency: 0.6, tint: [12, 6, -10]}
  trail:           {colour: [214, 192, 156], contrast: 0.1, frequency: 1.5, tint: [6, 4, 0]}
  grass:           {colour: [170, 160, 100], contrast: 0.25, frequency: 3.0, tint: [0, 0, 0]}
  dry_vegetation:  {colour: [120, 118, 78], contrast: 0.35, frequency: 2.5, tint: [25, 15, 0]}
  lush_vegetation: {colour: [92, 108, 62], contrast: 0.3, frequency: 2.5, tint: [0, 0, 0]}
  trunk:           {colour: [105, 85, 62], contrast: 0.2, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [150, 124, 96], contrast: 0.25, frequency: 2.0, tint: [0, 0, 0]}
  obstacle:        {colour: [150, 112, 86], contrast: 0.35, frequency: 1.0, tint: [35, 25, 15]}
  water:           {colour: [90, 110, 120], contrast: 0.1, frequency: 0.4, tint: [0, 0, 0]}
bushes: 2.2
trees: 0.0
rocks: 4.5
logs: 0.02
puddles: 0.0
grass_cover: 0.0
lush_share: 0.1
relief: 2.5
trail_width: 3.5
bush_size: [0.5, 1.4]
tree_height: [3.5, 6.0]
sky_zenith: [105, 155, 225]
sky_horizon: [222, 218, 208]
haze: 170.0
sun_elevation: 60
rock_size: [0.35, 1.3]
fences: 0.02
creeks: 0.0
creek_width: [1.5, 4.0]
flood: 0.0
view_pitch: [19.0, 3.0]
object_jitter: 0.35
light_jitter: 0.6
water_reflect: [0.4, 0.4]
water_mud: 0.0
foliage: 0.8
