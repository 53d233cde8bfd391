# Paso Robles grassland: rolling golden grass, oaks and shrubs, few rocks, ranch fences.
#
# One of the four biomes of the paper's Table 2, tuned so that `fewshot sparsify` labels
# about the paper's share of each class (paper_composition: % of the labelled pixels per
# offroad6 class; docs/synth.md has the measured table). It varies the light between views
# and the colour between objects, and its obstacles and water come in several kinds, so
# that no class is separable by colour alone.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: paso_robles
paper_composition: {ground: 20.5, grass: 42.4, vegetation: 25.6, obstacle: 1.7, water: 0.0, sky: 9.7}
appearance:
  ground:          {colour: [172, 136, 88], contrast: 0.18, frequency: 0.8, tint: [8, 4, -6]}
  trail:           {colour: [198, 166, 118], contrast: 0.1, frequency: 1.5, tint: [0, 0, 0]}
  grass:           {colour: [204, 170, 88], contrast: 0.3, frequency: 2.5, tint: [-25, 15, 0]}
  dry_vegetation:  {colour: [148, 128, 70], contrast: 0.3, frequency: 2.5, tint: [15, 10, 0]}
  lush_vegetation: {colour: [72, 100, 42], contrast: 0.3, frequency: 2.0, tint: [10, 10, 0]}
  trunk:           {colour: [98, 74, 50], contrast: 0.2, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [142, 108, 74], contrast: 0.2, frequency: 2.0, tint: [0, 0, 0]}
  obstacle:        {colour: [162, 148, 126], contrast: 0.3, frequency: 1.2, tint: [10, 5, 0]}
  water:           {colour: [80, 100, 110], contrast: 0.1, frequency: 0.4, tint: [0, 0, 0]}
bushes: 5.5
trees: 0.8
rocks: 1.8
logs: 0.03
puddles: 0.0
grass_cover: 0.97
lush_share: 0.5
relief: 3.0
# 1.2 m, not 1.5: at 1.5 the trail gave the sparse labels 4.1 points more ground and
# 3.6 less grass than Table 2 (mean of 9 seeds, 100 images at 320x240; docs/synth.md).
trail_width: 1.2
bush_size: [0.5, 1.3]
tree_height: [3.5, 6.0]
sky_zenith: [85, 140, 225]
sky_horizon: [195, 212, 235]
haze: 140.0
sun_elevation: 50
rock_size: [0.25, 0.9]
fences: 0.02
creeks: 0.0
creek_width: [1.5, 4.0]
flood: 0.0
view_pitch: [26.0, 4.0]
object_jitter: 0.3
light_jitter: 0.6
water_reflect: [0.4, 0.4]
water_mud: 0.0
foliage: 0.8
