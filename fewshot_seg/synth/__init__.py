"""A procedural multi-biome off-road world with ground truth (issue #7).

- :mod:`~fewshot_seg.synth.biomes`: the biome presets (densities, per-class colours).
- :mod:`~fewshot_seg.synth.world`: terrain, trails, grass, water, bushes, trees, logs, rocks;
  :mod:`~fewshot_seg.synth.generate` builds one from a biome and a seed.
- :mod:`~fewshot_seg.synth.raycast`: vectorised ray casting shared by camera and LiDAR.
- :mod:`~fewshot_seg.synth.camera`, :mod:`~fewshot_seg.synth.lidar`: the sensors.
- :mod:`~fewshot_seg.synth.segmenter_sim`: a simulated segmenter (range-dependent errors).
- :mod:`~fewshot_seg.synth.scenarios`: drive, popup, overhang, water.
- :mod:`~fewshot_seg.synth.dataset`, :mod:`~fewshot_seg.synth.log`: the writers behind
  `fewshot synth dataset` and `fewshot synth log`.
"""
