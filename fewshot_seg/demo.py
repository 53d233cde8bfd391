"""`fewshot demo` / `make demo`: the whole pipeline on the built-in synthetic world.

1. Synthetic datasets for three biomes (``fewshot synth dataset``): two are the
   out-of-biome training data, the third is the new biome the vehicle drives into.
2. The paper's few-shot experiment (``fewshot experiment``): the tiny Segmenter trained on
   the two biomes' sparse labels and evaluated zero-shot on the third, then retrained with
   10 sparse in-biome samples added and evaluated again (mIoU at the 0.5 confidence rule).
3. A ``popup`` drive in the third biome (``fewshot synth log``): a rock hidden behind a bush
   appears on approach, then the vehicle reverses. Its images are segmented by the few-shot
   model and fused into voxel maps with range-based and Bayesian fusion (``fewshot map``),
   which are scored against the ground truth (``fewshot map-eval``).
4. The frames of that drive worth labelling next (``fewshot select``), chosen for the
   zero-shot model (the one that has never seen the biome) against its training images,
   with CVAT / LabelMe pre-annotations: what closes the loop drive -> label -> retrain.

Everything goes under one folder with a ``report.md`` that holds the tables and links the
pictures. A folder that is not an earlier demo's is never replaced.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fewshot_seg.atomic import atomic_write_text
from fewshot_seg.errors import FewshotError

Step = Callable[[int, int, str], None]
"""Called as ``step(stage, stages, text)``: stage ``stage`` of ``stages`` is running."""

#: (out-of-biome, out-of-biome, new biome)
BIOMES = ("desert", "grassland", "forest")


@dataclass(frozen=True)
class DemoOptions:
    """Sizes of the demo; the defaults run in about five minutes on a 2-core CPU.

    Attributes:
        images: images generated per biome (70/10/20 train/val/test).
        size: (width, height) of the images and of the log's camera.
        epochs: training epochs of each run.
        shots: in-biome samples of the few-shot run(s); 0 (zero-shot) always runs.
        seed: seed of every generated piece and of training.
    """

    images: int = 120
    size: tuple[int, int] = (160, 120)
    epochs: int = 40
    shots: tuple[int, ...] = (10, 25)
    seed: int = 0


@dataclass
class DemoReport:
    """Sections of ``report.md``, in order."""

    title: str = "fewshot-seg demo"
    sections: list[tuple[str, str]] = field(default_factory=list)

    def add(self, heading: str, body: str) -> None:
        self.sections.append((heading, body.rstrip() + "\n"))

    def markdown(self) -> str:
        parts = [f"# {self.title}\n"]
        parts += [f"## {heading}\n\n{body}" for heading, body in self.sections]
        return "\n".join(parts)


def _experiment_yaml(options: DemoOptions, datasets: dict[str, str]) -> dict:
    a, b, new = BIOMES
    width, height = options.size
    crop = min(96, height)
    return {
        "name": "demo",
        "train": "tiny",
        "set": [
            f"epochs={options.epochs}",
            "batch_size=8",
            "optimizer.lr=0.05",
            f"augment.scale=[{width}, {height}]",
            "augment.ratio_range=[0.75, 1.5]",
            f"augment.crop=[{crop}, {crop}]",
            "augment.crop_prob=1.0",
            "validation.scale=null",
            "workers=0",
        ],
        "datasets": datasets,
        "settings": [
            {
                "name": _setting_name(),
                "out_of_biome": [f"{a}_sparse", f"{b}_sparse"],
                "in_biome": f"{new}_sparse",
                "shots": [0, *options.shots],
                "test": f"{new}_test",
            }
        ],
        "seeds": [options.seed],
        "checkpoint": "best",
        "eval": {"threshold": 0.5, "split": "test", "mode": "whole", "samples": 4},
        "caption": (
            "Tiny Segmenter trained from scratch on this CPU on synthetic biomes (no "
            "pretrained weights are downloaded); mIoU (%) at the paper's 0.5 confidence rule "
            f"on the {new} test split (dense labels)."
        ),
    }


def _setting_name() -> str:
    a, b, new = BIOMES
    return f"{new}_from_{a}_{b}"


def _copy_without_semantics(log: Path, dst: Path) -> Path:
    """The log as a vehicle records it: no precomputed semantics, so the model segments."""

    def skip(folder: str, names: list[str]) -> list[str]:
        return ["semantics"] if Path(folder) == log else []

    shutil.copytree(log, dst, ignore=skip)
    return dst


def run_demo(
    out: str | os.PathLike[str], options: DemoOptions = DemoOptions(), step: Step | None = None
) -> Path:
    """Run the demo pipeline into ``out`` and return the path of ``report.md``.

    Args:
        out: the demo's folder (``runs/demo`` from ``make demo``); an earlier demo's folder
            (one holding ``report.md``) is replaced, any other non-empty folder refused.
        options: sizes and seed.
        step: called as ``step(stage, stages, text)`` as each stage starts and with the
            training runs' news (a progress display).

    Raises:
        FewshotError: ``out`` is a non-empty folder that is not a demo's.
    """
    from fewshot_seg.data.stats import dataset_stats, to_markdown
    from fewshot_seg.evaluate.experiment import load_experiment, run_experiment
    from fewshot_seg.mapping.map_eval import evaluate_map, scores_markdown, write_map_eval
    from fewshot_seg.mapping.run import MapOptions, build_map
    from fewshot_seg.select.run import SelectOptions, select_frames
    from fewshot_seg.synth.dataset import DatasetOptions, write_synth_dataset
    from fewshot_seg.synth.log import LogOptions, write_synth_log

    out = Path(out)
    stages = len(BIOMES) + 1 + 1 + 3 + 1
    done = [0]

    def say(text: str, advance: bool = True) -> None:
        if advance:
            done[0] += 1
        if step is not None:
            step(done[0], stages, text)

    if out.exists():
        if any(out.iterdir()) and not (out / "report.md").is_file():
            raise FewshotError(out, "exists and is not a demo folder (no report.md): not replaced")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    report = DemoReport()
    timings: list[tuple[str, float]] = []
    started = time.perf_counter()

    def lap(name: str, since: float) -> float:
        now = time.perf_counter()
        timings.append((name, now - since))
        return now

    # 1. Datasets ------------------------------------------------------------------------
    t = time.perf_counter()
    datasets: dict[str, str] = {}
    for index, biome in enumerate(BIOMES):
        say(f"rendering {options.images} images of the {biome} biome (fewshot synth dataset)")
        write_synth_dataset(
            out / "datasets" / biome,
            biome,
            options.images,
            options.seed + index,
            DatasetOptions(size=options.size),
        )
        datasets[f"{biome}_sparse"] = f"datasets/{biome}/sparse6"
        datasets[f"{biome}_test"] = f"datasets/{biome}/dense6"
    t = lap("synthetic datasets", t)
    composition = dataset_stats([out / datasets[f"{b}_sparse"] for b in BIOMES], by="biome")
    report.add(
        "Datasets",
        f"Three synthetic biomes, {options.images} images each at "
        f"{options.size[0]}x{options.size[1]} (`fewshot synth dataset`), labelled sparsely "
        "and coarsely by the paper's rules (`fewshot sparsify`). "
        f"Training on **{BIOMES[0]}** and **{BIOMES[1]}**; **{BIOMES[2]}** is the new "
        "biome. Composition of the sparse labels (`fewshot stats`, % of labelled pixels):\n\n"
        + to_markdown(composition),
    )

    # 2. The few-shot experiment -----------------------------------------------------------
    say("training the tiny Segmenter zero-shot and few-shot, evaluating on the new biome")
    config = out / "experiment.yaml"
    atomic_write_text(config, yaml.safe_dump(_experiment_yaml(options, datasets), sort_keys=False))
    experiment = load_experiment(config, data_root=out)
    result = run_experiment(
        experiment, out / "experiment", step=lambda text: say(text, advance=False)
    )
    t = lap("training and evaluation", t)
    runs = out / "experiment" / "runs"
    zero_shot_run = runs / f"{_setting_name()}_n0_seed{options.seed}"
    few_shot_run = runs / f"{_setting_name()}_n{max(options.shots)}_seed{options.seed}"
    report.add(
        "Segmentation: zero-shot vs few-shot (`fewshot experiment`)",
        _demote_headings(result.table_markdown, 2)
        + "\n"
        + _figure("mIoU against in-biome shots", result.plot_path, out)
        + _figure("Confusion matrix, few-shot", few_shot_run / "eval" / "confusion.png", out)
        + _figure("Confusion matrix, zero-shot", zero_shot_run / "eval" / "confusion.png", out)
        + "".join(
            _figure(f"Few-shot prediction: {p.stem}", p, out)
            for p in sorted((few_shot_run / "eval" / "samples").glob("*.png"))[:3]
        ),
    )

    # 3. The map ---------------------------------------------------------------------------
    say(f"simulating a popup drive in the {BIOMES[2]} biome (fewshot synth log)")
    log = out / "logs" / "popup"
    write_synth_log(
        log,
        "popup",
        BIOMES[2],
        options.seed,
        LogOptions(size=options.size, rate_hz=2.5, azimuth_steps=600),
    )
    recorded = _copy_without_semantics(log, out / "logs" / "popup_camera_only")
    t = lap("synthetic drive", t)
    checkpoint = few_shot_run / "checkpoints" / "best.safetensors"
    scores = []
    for fusion in ("range", "bayes"):
        say(f"mapping the drive with the few-shot model, {fusion} fusion (fewshot map)")
        folder = out / "maps" / fusion
        build_map(recorded, folder, MapOptions(fusion=fusion, checkpoint=checkpoint))
        scores += evaluate_map(folder, recorded, compare=())
    write_map_eval(scores, out / "maps" / "eval", out / "maps" / "range", recorded)
    # The same drive with the log's simulated segmenter (a stronger one than a tiny model
    # trained for minutes): isolates what the fusion rule itself does with the hazard.
    say("mapping the drive with the simulated segmenter's semantics, range vs bayes")
    build_map(log, out / "maps" / "simulated_range", MapOptions(fusion="range"))
    simulated = evaluate_map(out / "maps" / "simulated_range", log)
    write_map_eval(
        simulated, out / "maps" / "simulated_eval", out / "maps" / "simulated_range", log
    )
    t = lap("mapping and map evaluation", t)
    report.add(
        "Semantic voxel map: range-based vs Bayesian fusion (`fewshot map`, `fewshot map-eval`)",
        f"The popup drive in the {BIOMES[2]} biome, segmented by the few-shot model "
        f"(`{checkpoint.relative_to(out)}`), fused at 0.2 m voxels. Voxel IoU (%) over the "
        "ground-truth voxels the map classes; hazard response = scans from the rock's first "
        "close view until half its close-seen voxels are obstacle; degraded = share of the "
        "voxels correct before the reverse that are wrong at the end.\n\n"
        + scores_markdown(scores)
        + "\nThe same drive fused from the log's simulated segmenter (ground truth corrupted by "
        "range-dependent boundary bleeding and class confusion), which sees the rock:\n\n"
        + scores_markdown(simulated)
        + "\n"
        + _figure("Top view, range fusion", out / "maps" / "range" / "bev.png", out)
        + _figure("Top view, Bayesian fusion", out / "maps" / "bayes" / "bev.png", out),
    )
    # 4. What to label next ----------------------------------------------------------------
    say("choosing the frames of the drive to label next (fewshot select)")
    zero_shot = zero_shot_run / "checkpoints" / "best.safetensors"
    selection = select_frames(
        recorded,
        zero_shot,
        out / "select",
        SelectOptions(
            budget=6,
            min_gap_s=2.0,
            against=tuple(out / datasets[f"{b}_sparse"] for b in BIOMES[:2]),
        ),
    )
    t = lap("frame selection", t)
    rows = "".join(
        f"| {int(r['rank'])} | {r['frame']} | {r['reason']} | {r['why']} | {r['score']:.2f} |\n"
        for _, r in selection.iterrows()
    )
    report.add(
        "What to label next (`fewshot select`)",
        f"The frames of the popup drive worth labelling, for the zero-shot model "
        f"(`{zero_shot.relative_to(out)}`, trained on {BIOMES[0]} and {BIOMES[1]} only), "
        "scored by the reverse, uncertainty, entropy, rarity and novelty against its training "
        "images, at least 2 s apart. `select/annotations.xml` (CVAT 1.1) and "
        "`select/images/*.json` (LabelMe) hold its confident prediction as polygons, ready "
        "to correct.\n\n| rank | frame | reason | why | score |\n|---:|---|---|---|---:|\n"
        + rows
        + "\n"
        + _figure("The picks and their pre-annotations", out / "select" / "preview.png", out),
    )
    timings.append(("total", time.perf_counter() - started))
    report.add(
        "Time",
        "| stage | seconds |\n|---|---:|\n"
        + "".join(f"| {name} | {seconds:.0f} |\n" for name, seconds in timings),
    )
    path = out / "report.md"
    atomic_write_text(path, report.markdown())
    return path


def _demote_headings(markdown: str, levels: int) -> str:
    """Markdown with every heading moved down ``levels`` levels (to nest it in the report)."""
    return "\n".join(
        "#" * levels + line if line.startswith("#") else line for line in markdown.splitlines()
    )


def _figure(title: str, path: Path | None, root: Path) -> str:
    if path is None or not Path(path).is_file():
        return f"*{title}: not drawn (matplotlib missing)*\n\n"
    return f"**{title}**\n\n![{title}]({Path(path).relative_to(root)})\n\n"
