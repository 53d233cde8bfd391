# Southern California chaparral: creeks, streams and flooded ground in a shrub-covered
# canyon, boulders and logs along the banks, fences; the view looks down into it.
#
# One of the four biomes of the paper's Table 2, tuned so that `fewshot sparsify` labels
# about the paper's share of each class (paper_composition: % of the labelled pixels per
# offroad6 class; docs/synth.md has the measured table). It varies the light between views
# and the colour between objects, and its obstacles and water come in several kinds, so
# that no class is separable by colour alone.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: chaparral
paper_composition: {ground: 43.6, grass: 5.1, vegetation: 12.0, obstacle: 6.4, water: 30.4, sky: 2.6}
appearance:
  ground:          {colour: [150, 128, 100], contrast: 0.2, frequency: 0.8, tint: [10, 4, -10]}
  trail:           {colour: [176, 154, 124], contrast: 0.12, frequency: 1.5, tint: [6, 4, 0]}
  grass:           {colour: [170, 156, 96], contrast: 0.25, frequency: 2.5, tint: [-10, 10, 0]}
  dry_vegetation:  {colour: [116, 114, 80], contrast: 0.35, frequency: 3.0, tint: [15, 5, -5]}
  lush_vegetation: {colour: [70, 94, 58], contrast: 0.3, frequency: 3.0, tint: [5, 10, 0]}
  trunk:           {colour: [84, 70, 56], contrast: 0.2, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [122, 100, 78], contrast: 0.25, frequency: 2.0, tint: [10, 5, 0]}
  obstacle:        {colour: [140, 134, 124], contrast: 0.35, frequency: 1.2, tint: [20, 12, 4]}
  water:           {colour: [92, 104, 104], contrast: 0.15, frequency: 0.4, tint: [10, 8, 0]}
bushes: 3.0
trees: 0.15
rocks: 4.0
logs: 0.15
puddles: 1.0
grass_cover: 0.12
lush_share: 0.4
relief: 3.0
trail_width: 2.8
bush_size: [0.6, 1.5]
tree_height: [3.5, 6.0]
sky_zenith: [100, 150, 220]
sky_horizon: [210, 210, 215]
haze: 110.0
sun_elevation: 55
rock_size: [0.3, 1.0]
fences: 0.02
creeks: 3.5
creek_width: [2.0, 6.0]
# 36 % of the land within 6 m of the trail wet: with the creeks and puddles, about
# Table 2's water share (before, 22 % of the whole field flooded, creeks aside).
flood: 0.36
view_pitch: [36.0, 5.0]
object_jitter: 0.35
light_jitter: 0.6
water_reflect: [0.15, 0.7]
water_mud: 0.6
foliage: 0.8
