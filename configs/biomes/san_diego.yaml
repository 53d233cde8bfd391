# San Diego grassland: tall grass and dense coastal sage scrub that close the view, a
# few small rocks and puddles.
#
# One of the four biomes of the paper's Table 2, tuned so that `fewshot sparsify` labels
# about the paper's share of each class (paper_composition: % of the labelled pixels per
# offroad6 class; docs/synth.md has the measured table). It varies the light between views
# and the colour between objects, and its obstacles and water come in several kinds, so
# that no class is separable by colour alone.
#
# Every key: docs/synth.md, "Biomes" (the schema: fewshot_seg/synth/biomes.py, Biome).
name: san_diego
paper_composition: {ground: 20.2, grass: 32.4, vegetation: 44.3, obstacle: 0.3, water: 0.9, sky: 1.9}
appearance:
  ground:          {colour: [118, 98, 78], contrast: 0.18, frequency: 0.8, tint: [6, 4, -4]}
  trail:           {colour: [150, 130, 104], contrast: 0.1, frequency: 1.5, tint: [0, 0, 0]}
  grass:           {colour: [138, 150, 78], contrast: 0.3, frequency: 2.5, tint: [30, 10, 0]}
  dry_vegetation:  {colour: [100, 104, 70], contrast: 0.35, frequency: 3.0, tint: [20, 10, 0]}
  lush_vegetation: {colour: [56, 96, 52], contrast: 0.3, frequency: 2.5, tint: [10, 15, 5]}
  trunk:           {colour: [70, 58, 46], contrast: 0.2, frequency: 3.0, tint: [0, 0, 0]}
  log:             {colour: [100, 82, 62], contrast: 0.2, frequency: 2.0, tint: [0, 0, 0]}
  obstacle:        {colour: [112, 110, 104], contrast: 0.25, frequency: 1.2, tint: [0, 0, 0]}
  water:           {colour: [70, 86, 90], contrast: 0.1, frequency: 0.4, tint: [0, 0, 0]}
bushes: 15.0
trees: 0.3
rocks: 1.5
logs: 0.02
puddles: 4.0
grass_cover: 0.95
lush_share: 0.5
relief: 3.0
trail_width: 1.0
bush_size: [0.8, 1.8]
tree_height: [3.5, 6.0]
sky_zenith: [110, 150, 210]
sky_horizon: [205, 210, 215]
haze: 100.0
sun_elevation: 45
rock_size: [0.2, 0.5]
fences: 0.0
creeks: 0.0
creek_width: [1.5, 4.0]
flood: 0.0
view_pitch: [36.0, 5.0]
object_jitter: 0.3
light_jitter: 0.6
water_reflect: [0.2, 0.6]
water_mud: 0.5
foliage: 0.8
