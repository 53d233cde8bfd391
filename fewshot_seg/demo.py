"""`fewshot demo` / `make demo`: the pipeline end to end on generated data.

What runs depends on what has landed: today a generated source in the YCOR layout is
remapped to offroad6 and its composition table computed; the synthetic multi-biome world,
training, evaluation and mapping join as their issues land. Everything goes under one output
folder with a ``report.md`` a person can read.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fewshot_seg.atomic import atomic_write_text
from fewshot_seg.errors import FewshotError

Step = Callable[[str], None]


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


def run_demo(out: str | os.PathLike[str], seed: int = 0, step: Step | None = None) -> Path:
    """Run the demo pipeline into ``out`` (replaced if it exists) and return report.md.

    Args:
        out: the demo's folder (``runs/demo`` from ``make demo``).
        seed: seed of every generated piece.
        step: called with a one-line description as each stage starts (progress display).
    """
    from fewshot_seg.data.remap import RemapOptions, remap_dataset
    from fewshot_seg.data.stats import dataset_stats, to_markdown
    from fewshot_seg.data.toy import write_toy_yamaha

    out = Path(out)
    say = step or (lambda _text: None)
    if out.exists():
        # Replace only an earlier demo's folder, never a folder of the user's.
        if any(out.iterdir()) and not (out / "report.md").is_file():
            raise FewshotError(out, "exists and is not a demo folder (no report.md): not replaced")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    report = DemoReport()

    say("generating a source dataset in the YCOR release layout")
    source = write_toy_yamaha(out / "source" / "yamaha_v0", train=24, valid=8, seed=seed)
    report.add(
        "Source",
        f"Generated {source.relative_to(out)}: 32 scenes stored exactly as the YCOR release "
        "stores them (`{train,valid}/iid*/rgb.jpg` + palette `labels.png`).",
    )

    say("remapping to the paper's 6 classes (fewshot remap yamaha)")
    train = out / "datasets" / "train"
    test = out / "datasets" / "test"
    remap_dataset("yamaha", source, train, RemapOptions(keep_splits=("train",)))
    remap_dataset("yamaha", source, test, RemapOptions(keep_splits=("test",), crop_bottom=6))
    report.add(
        "Remap",
        "`fewshot remap yamaha` wrote two dataset folders in offroad6: "
        f"`{train.relative_to(out)}` (train split) and `{test.relative_to(out)}` (the valid "
        "folder as test split, the hood rows cropped as the paper's test protocol does).",
    )

    say("dataset composition (fewshot stats)")
    table = dataset_stats([train, test], by="split")
    report.add("Dataset composition (`fewshot stats --by split`)", to_markdown(table))

    report.add(
        "Not yet in this demo",
        "Training Segmenter, evaluation at the 0.5 confidence rule, the synthetic multi-biome "
        "world and the semantic voxel map join this report as their issues land "
        "(see `fewshot --help`: their commands say so with exit code 2 until then).",
    )
    path = out / "report.md"
    atomic_write_text(path, report.markdown())
    return path
