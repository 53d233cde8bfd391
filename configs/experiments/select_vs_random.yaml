# Does `fewshot select` choose better shots than chance? The label-efficiency experiment
# (docs/select.md, "Is it worth it?"), on the synthetic world, sized for a 2-core CPU.
#
# One command builds everything (no dataset to prepare) and continues where it stopped:
#   fewshot experiment select_vs_random --out runs/select_vs_random
# then copy runs/select_vs_random/report.md and miou_vs_budget.png to docs/results/
# (select_vs_random.md, select_vs_random_miou_vs_budget.png).
#
# 1. The demo's world (fewshot_seg/workflows/new_biome_world.py): its out-of-biome biomes as
#    sparse synthetic datasets; in its new biome a survey drive through the vehicle's forward
#    camera (two pop-up rocks, a reverse each, an intervention, then a plain drive), a
#    held-out survey of other worlds (every frame, dense labels: the test set) and a popup
#    drive. The drives' camera is the demo's (the `fewshot synth log` default).
# 2. Per seed, the zero-shot model: the demo's recipe (configs/train/demo_cpu.yaml with the
#    demo's size overrides) on the out-of-biome data.
# 3. Per seed, strategy and budget, the frames of the survey: `random` (uniform over the
#    survey's frames, the run's seed) and each selection method of `fewshot select`
#    (configs/select/default.yaml with the entry's --set, the seed's zero-shot model). Picks
#    are labelled from the drive's ground truth by the sparsify rules (fewshot synth
#    frames-to-dataset) and added to the out-of-biome data.
# 4. Few-shot runs from the zero-shot encoder, scored on the held-out drive (0.5 rule);
#    each model maps the popup drive (range fusion) for the hazard response.
#
# Time on the 2-core machine: see the Time section of docs/results/select_vs_random.md.
#
# Keys left out take the demo's values (fewshot_seg.workflows.demo_options.DemoOptions:
# images, size, epochs, the drives' camera; its biomes), so this experiment follows the demo.
name: select_vs_random
kind: frame_selection
train: demo_cpu
set: []                     # extra --set for every run, after the demo's overrides
world:
  out_of_biome: demo        # fewshot_seg.workflows.demo.OUT_OF_BIOME (or a list of biomes)
  new_biome: demo           # fewshot_seg.workflows.demo.NEW_BIOME
  seed: 0                   # the world's seed: datasets seed + i, survey seed, held-out seed + 1
strategies:
  - random
  # the default: the most typical frame of each stretch of the drive
  - {name: stratified, set: [method=stratified, event_picks=false]}
  # the same stretches, each taking its frame of highest class-balanced entropy
  - {name: balanced, set: [method=balanced, event_picks=false]}
  # and after one pick per reverse / intervention window
  - {name: balanced-events, set: [method=balanced, event_picks=true]}
  # the default's stretches, typicality measured on the layout embedding (docs/select.md)
  - {name: stratified-layout, set: [method=stratified, event_picks=false, embedding=layout]}
  # measured before the Lovasz term (5 seeds, docs/results/select_vs_random.md) and left out
  # for the time: {name: stratified-events, set: [method=stratified, event_picks=true]},
  # {name: badge-events, set: [method=badge, event_picks=true]}; earlier (3 seeds) score,
  # kcenter, typiclust, badge
budgets: [5, 10, 25]
ablation_budgets: []
seeds: [0, 1, 2, 3, 4]
# 15 few-shot epochs, not the demo's 30, so that the 75 few-shot runs (5 strategies, 5 seeds)
# and their maps fit in an hour on a 2-core CPU with the world and the five zero-shot models
# (about 44 minutes in all on the machine of docs/results/select_vs_random.md); with the
# demo's in-biome share (40 % of each epoch's draws are the picks) each training pick is
# still drawn 5 (budget 25) to 25 (budget 5) times an epoch.
finetune_epochs: 15
select:
  config: default           # configs/select/<name>.yaml
  min_gap_s: 2.0
sparsify: {max_labeled: 0.3, margin: 2, seed: 0}
eval: {threshold: 0.5, samples: 0}
hazard_map: true            # map the popup drive with every model (range fusion)
threads: 1                  # torch threads of this process (selection); runs take cores // jobs
jobs: 0                     # runs, maps and world pieces at once; 0 = one per core
