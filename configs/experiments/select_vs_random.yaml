# Does `fewshot select` choose better shots than chance? The label-efficiency experiment
# (docs/select.md, "Is it worth it?"), on the synthetic world, sized for a 2-core CPU.
#
# One command builds everything (no dataset to prepare) and continues where it stopped:
#   fewshot experiment select_vs_random --out runs/select_vs_random
# then copy runs/select_vs_random/report.md and miou_vs_budget.png to docs/results/
# (select_vs_random.md, select_vs_random_miou_vs_budget.png).
#
# 1. The demo's world (fewshot_seg/workflows/demo.py): its out-of-biome biomes (OUT_OF_BIOME) as
#    sparse synthetic datasets; in its new biome (NEW_BIOME) a survey drive with labels
#    (two pop-up rocks, a reverse each, an intervention, then a plain drive), a held-out
#    survey of other worlds (every frame, dense labels: the test set) and a popup drive.
# 2. Per seed, the zero-shot model: the demo's recipe (configs/train/demo_cpu.yaml with the
#    demo's size overrides) on the out-of-biome data.
# 3. Per seed, strategy and budget, the frames of the survey: `select` (the default
#    scoring, configs/select/default.yaml, with the seed's zero-shot model), `random`
#    (uniform over the survey's frames, the run's seed), `uncertainty` (that signal alone,
#    no diversity term); the ablation `select-no-<signal>` (one weight 0) at
#    ablation_budgets. Picks are labelled from the drive's ground truth by the sparsify
#    rules (fewshot synth frames-to-dataset) and added to the out-of-biome data.
# 4. Few-shot runs from the zero-shot encoder, scored on the held-out drive (0.5 rule);
#    each model maps the popup drive (range fusion) for the hazard response.
#
# Time on the shared 2-core machine: 29 min 21 s for the whole grid (3 seeds, budgets
# 5 / 10 / 25, the ablation at 10), two torch threads; the result is in
# docs/results/select_vs_random.md.
#
# Keys left out take the demo's values (fewshot_seg.workflows.demo.DemoOptions: images, size,
# epochs, finetune epochs; its biomes), so this experiment follows the demo's recipe.
name: select_vs_random
kind: frame_selection
train: demo_cpu
set: []                     # extra --set for every run, after the demo's overrides
world:
  out_of_biome: demo        # fewshot_seg.workflows.demo.OUT_OF_BIOME (or a list of biomes)
  new_biome: demo           # fewshot_seg.workflows.demo.NEW_BIOME
  seed: 0                   # the world's seed: datasets seed + i, survey seed, held-out seed + 1
  drive:                    # the three drives (fewshot synth log); left out: the demo's
    rate_hz: 2.5
    azimuth_steps: 600
    # The measured run (docs/results/select_vs_random.md) had the forward camera, 6 degrees
    # down; the demo's drives now look down as the new biome's dataset views do (36).
    camera_pitch_deg: 6.0
strategies: [select, random, uncertainty]
budgets: [5, 10, 25]
ablation_budgets: [10]      # select-no-<signal> for each signal, at these budgets
seeds: [0, 1, 2]
# 20 few-shot epochs, not the demo's 30, so that the 45 few-shot runs fit a 2-core CPU in
# under 45 minutes; with the demo's in-biome share (40 % of each epoch's draws are the
# picks) each training pick is still drawn 5 (budget 25) to 25 (budget 5) times an epoch.
finetune_epochs: 20
select:
  config: default           # configs/select/<name>.yaml
  min_gap_s: 2.0
sparsify: {max_labeled: 0.3, margin: 2, seed: 0}
eval: {threshold: 0.5, samples: 0}
hazard_map: true            # map the popup drive with every model (range fusion)
threads: 0                  # torch threads; 0 = the faster of 1 and all cores, timed
