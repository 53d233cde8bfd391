"""One cell of an experiment grid: its training (resumed where an attempt stopped), its checkpoint.

Used by the grid (:mod:`fewshot_seg.workflows.experiment`) and by the launcher that runs its
cells here, in worker processes or as SLURM jobs (:mod:`fewshot_seg.workflows.launch`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.workflows.experiment_config import Experiment, RunSpec

StepCallback = Callable[[str], None]


def train_cell(experiment: Experiment, spec: RunSpec, run: Path, *, step: StepCallback) -> None:
    """Train one cell into ``run``, resuming what an interrupted attempt left there."""
    from fewshot_seg.train import compose, load_train_config, train_run

    config = composition = None
    if (run / "config.yaml").is_file():
        state = RunFolder(run).state.is_file()
        step(f"{spec.name}: {'resuming training' if state else 'restarting training'}")
    else:
        config_overrides = [*experiment.overrides, f"seed={spec.seed}"]
        config = load_train_config(experiment.train, config_overrides)
        setting = spec.setting
        in_biome = None
        if spec.shots > 0:
            # The config's validation: shots > 0 need an in_biome dataset.
            assert setting.in_biome is not None
            in_biome = experiment.datasets[setting.in_biome]
        composition = compose(
            [experiment.datasets[n] for n in setting.out_of_biome],
            in_biome=in_biome,
            shots=spec.shots if spec.shots > 0 else None,
            seed=spec.seed,
            val_fraction=config.in_biome_val_fraction,
        )
        step(f"{spec.name}: training ({len(composition.of_role('train'))} train samples)")
    train_run(run, config=config, composition=composition, resume=True)


def checkpoint_of(run: Path, which: str) -> Path:
    """The run's ``best`` (when it has one) or ``last`` checkpoint."""
    return RunFolder(run).checkpoint(which, fallback=True)
