"""The demo's world and recipe: its biomes, sizes, training overrides and checkpoints.

Other experiments on the demo's world (``fewshot experiment`` of ``kind: frame_selection``)
take them from here, so that they follow the demo (docs/synth.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: the demo's CLI starts without torch or the mapper
    from fewshot_seg.mapping.build_map import MapOptions
    from fewshot_seg.synth.log import LogOptions

#: The out-of-biome training biomes and the new biome (the paper's Table 2 biomes).
OUT_OF_BIOME = ("mojave", "paso_robles", "san_diego")
NEW_BIOME = "chaparral"
BIOMES = (*OUT_OF_BIOME, NEW_BIOME)

#: The checkpoint each grid scores and hands on. The zero-shot run is chosen by its
#: out-of-biome validation mIoU (60 images); a few-shot run's validation split is 20 % of its
#: shots (2 or 5 images), too few to choose by: on twelve runs (two seeds, 10 and 25 shots,
#: four recipes) the last checkpoint scored 0.2 to 17 mIoU above the best-by-validation one
#: on the test split in nine and 0.3 to 1.5 below in three (docs/synth.md).
CHECKPOINT = {"zero_shot": "best", "few_shot": "last"}


@dataclass(frozen=True)
class DemoOptions:
    """Sizes and recipe of the demo; the defaults are what ``make demo`` runs.

    Attributes:
        images: images generated per biome (70/10/20 train/val/test).
        size: (width, height) of the images and of the log's camera.
        epochs: training epochs of the zero-shot (out-of-biome) run.
        finetune_epochs: training epochs of each few-shot run, which starts from the
            zero-shot run's encoder.
        shots: in-biome samples of the few-shot run(s); 0 (zero-shot) always runs.
        seed: seed of every generated piece and of training.
        threads: torch CPU threads; 0 = the faster of 1 and every core, timed at the start
            (on a loaded machine one thread can be several times faster than two).
        semantic_range: the maps' ``semantic_range`` (m; 0 = no limit): LiDAR points
            farther away add geometry but no class. 15 m doubled the learned-model maps'
            voxel mIoU (12 to 24 on the popup drive, docs/synth.md): in a 160x120 image a
            far object is a few pixels, and its label is mostly wrong.
        overrides: extra ``--set key=value`` for every training run (recipe experiments,
            e.g. ``sampling.mode=uniform``).
        select_config: the ``fewshot select`` config that picks the shots
            (``configs/select/<name>.yaml`` or a path).
        jobs: few-shot runs trained at once, each in a process of its own with an even share
            of the cores (``fewshot experiment --jobs``), and processes rendering the world;
            0 = one per core, 1 = everything in this process.
        rate_hz: the drives' scan (and camera) rate; the survey's frames are its frames.
        azimuth_steps: the drives' LiDAR firings per revolution.
        model_scale: the model validates and segments the images resized to this multiple
            of :attr:`size` (``validation.scale``, which the checkpoints record and
            evaluation, ``fewshot select`` and the maps follow); training crops are cut
            from images at :attr:`size`. The decoder's masks are made on the patch grid
            (20x15 patches of 8 px at 160x120, where a small rock is one or two): at twice
            the size it has four times the patches. 2 raised every seed's IoUs and its map
            scores but seed 0's pre-alarm (docs/training.md, "Inference size"), for about
            5.5x the inference time.
        refine: how the few-shot models' probabilities are refined before they are scored
            and mapped (``fewshot eval --refine``, ``fewshot map --refine``): ``guided``, the
            guided filter with the image (:mod:`fewshot_seg.evaluate.refine`), or ``none``.
            The guided filter raised every class's IoU on the held-out survey of each seed
            measured, and the maps' voxel mIoU, but delayed the range rule's hazard
            response by a scan on seeds 0 and 1 (docs/results/demo_seeds.md).
    """

    images: int = 120
    size: tuple[int, int] = (160, 120)
    epochs: int = 40
    finetune_epochs: int = 30
    shots: tuple[int, ...] = (10, 25)
    seed: int = 0
    threads: int = 0
    semantic_range: float = 15.0
    overrides: tuple[str, ...] = ()
    select_config: str = "default"
    jobs: int = 0
    rate_hz: float = 2.5
    azimuth_steps: int = 600
    model_scale: int = 2
    refine: str = "guided"

    def parallel_runs(self) -> int:
        """:attr:`jobs`, 0 resolved to the cores this process may use."""
        from fewshot_seg.core.parallel import default_workers

        return self.jobs or default_workers()

    def drive_options(self) -> LogOptions:
        """The :class:`~fewshot_seg.synth.log.LogOptions` of the demo's drives in the new biome.

        Its image size, :attr:`rate_hz` (2.5 scans/s), :attr:`azimuth_steps` (600 firings
        per revolution), and the vehicle's forward camera at ``fewshot synth log``'s default
        pitch: the shots are frames of that camera (the paper's protocol), so nothing about
        the view is special to the demo.
        """
        from fewshot_seg.synth.log import LogOptions

        return LogOptions(size=self.size, rate_hz=self.rate_hz, azimuth_steps=self.azimuth_steps)

    def map_options(self, fusion: str, checkpoint: Path | None = None) -> MapOptions:
        """The :class:`~fewshot_seg.mapping.build_map.MapOptions` of the demo's maps.

        ``fusion``, segmented by ``checkpoint`` (None: the log's semantics) at the size it
        was validated at (as ``fewshot map --checkpoint`` resizes the images) and refined
        as :attr:`refine` says, classes from points within :attr:`semantic_range`.
        """
        from fewshot_seg.evaluate.refine import refinement
        from fewshot_seg.mapping.build_map import MapOptions

        reach = self.semantic_range or None  # scale None: the checkpoint's validation size
        refine = refinement(self.refine) if checkpoint is not None else None
        return MapOptions(fusion=fusion, checkpoint=checkpoint, semantic_range=reach, refine=refine)

    def model_size(self) -> tuple[int, int]:
        """(width, height) the model validates and segments at: :attr:`size` x the scale."""
        return (self.size[0] * self.model_scale, self.size[1] * self.model_scale)


def recipe_overrides(options: DemoOptions, epochs: int, pretrained: Path | None) -> list[str]:
    """The ``--set`` overrides of ``configs/train/demo_cpu.yaml`` that the demo's runs use.

    ``epochs``, the scale and crop that follow ``options.size``, the validation size
    (:meth:`DemoOptions.model_size`), ``options.overrides`` and,
    for a few-shot run, the encoder to start from (``pretrained``). Other experiments on
    the demo's world (``fewshot experiment`` of ``kind: frame_selection``) take them from
    here, so they follow the demo's recipe.
    """
    width, height = options.size
    crop = min(96, height)
    model_width, model_height = options.model_size()
    overrides = [
        f"epochs={epochs}",
        f"augment.scale=[{width}, {height}]",
        f"augment.crop=[{crop}, {crop}]",
        f"validation.scale=[{model_width}, {model_height}]",
        *options.overrides,
    ]
    if pretrained is not None:
        overrides.append(f"model.pretrained={pretrained.resolve()}")
    return overrides
