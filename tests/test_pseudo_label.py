"""`fewshot pseudo-label`: a model's confident predictions written as a dataset.

The expected labels are computed here from `fewshot predict --save-probs`'s probabilities
with numpy (argmax where the top probability reaches the threshold, 255 elsewhere),
compared only where neither the threshold nor the top-two order is a near-tie of the
float16 probabilities.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import yaml
from conftest import assert_one_line_error, run_cli, tree_digest

from fewshot_seg.core.ontology import IGNORE_INDEX, load_ontology
from fewshot_seg.evaluate.inference import InferenceOptions
from fewshot_seg.evaluate.pseudo_label import PseudoLabelOptions, pseudo_label_dataset
from fewshot_seg.formats.dataset import read_dataset
from tests.support.evaluate import make_checkpoint, make_dataset, tiny_model

# A random tiny model is unsure everywhere (its top probability is about 1/6 to 1/3): a
# threshold among its values labels some pixels and leaves the rest, as 0.9 does for a
# trained one.
THRESHOLD = 0.25
# Float16 probabilities: a pixel this close to the threshold, or with its two top classes
# this close, may fall either way.
TIE = 2e-3


@pytest.fixture
def source(tmp_path):
    data = make_dataset(tmp_path / "survey", count=5, split="train", seed=3)
    checkpoint = make_checkpoint(tmp_path / "model.safetensors", seed=1)
    return data, checkpoint


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_labels_are_the_models_confident_classes(tmp_path, source):
    data, checkpoint = source
    # The frames labelled by hand: a dataset holding two of the survey's ids.
    hand = make_dataset(tmp_path / "hand", count=2, split="train", seed=9)
    before = tree_digest(data)
    out = tmp_path / "pseudo"
    result = run_cli("pseudo-label", checkpoint, data, "--out", out, "--exclude", hand,
                     "--threshold", str(THRESHOLD), "--device", "cpu")  # fmt: skip
    assert result.code == 0, result.stderr
    assert result.stdout.startswith(f"wrote {out} (3 images, 2 excluded, ")
    assert tree_digest(data) == before  # the input is never modified
    probs_dir = tmp_path / "probs"
    predicted = run_cli("predict", checkpoint, data / "images", "--out", probs_dir,
                        "--save-probs", "--device", "cpu")  # fmt: skip
    assert predicted.code == 0, predicted.stderr

    source_set, pseudo = read_dataset(data), read_dataset(out)
    originals = {s.id: s for s in source_set.samples()}
    assert [s.id for s in pseudo.samples()] == ["img02", "img03", "img04"]
    labelled = 0
    for sample in pseudo.samples():
        original = originals[sample.id]
        assert sample.split == original.split and sample.biome == original.biome
        assert _sha(sample.image) == _sha(original.image)  # the image itself, copied
        label = pseudo.read_label(sample)
        probs = np.load(probs_dir / f"{sample.id}.npy").astype(np.float64)
        top2 = np.sort(probs, axis=0)[-2:]
        expected = np.where(top2[1] >= THRESHOLD, probs.argmax(0), IGNORE_INDEX)
        clear = (np.abs(top2[1] - THRESHOLD) > TIE) & (top2[1] - top2[0] > TIE)
        assert clear.mean() > 0.9  # near-ties are a small share
        assert np.array_equal(label[clear], expected[clear])
        labelled += int((label != IGNORE_INDEX).sum())
    # Some pixels got a class, some did not: the threshold really cut.
    pixels = sum(pseudo.read_label(s).size for s in pseudo.samples())
    assert 0 < labelled < pixels
    # The printed share is that of the written labels.
    assert f", {100 * labelled / pixels:.1f}% of the pixels labelled at {THRESHOLD})" in (
        result.stdout
    )
    info = yaml.safe_load((out / "dataset.yaml").read_text())
    assert info["ontology"] == "offroad6" and info["pseudo_labels"]["threshold"] == THRESHOLD
    assert info["pseudo_labels"]["excluded"] == 2
    assert info["pseudo_labels"]["checkpoint"] == str(checkpoint.resolve())


def test_a_label_is_not_taken_from_the_source(tmp_path, source):
    """The source's own labels play no part: a dataset without any gets the same output."""
    data, checkpoint = source
    first = tmp_path / "a"
    assert run_cli("pseudo-label", checkpoint, data, "--out", first, "--threshold", "0.25",
                   "--device", "cpu").code == 0  # fmt: skip
    for label in (data / "labels").iterdir():  # a copy whose labels are all unlabelled
        label.write_bytes((first / "labels" / label.name).read_bytes())
    second = tmp_path / "b"
    options = PseudoLabelOptions(threshold=0.25, inference=InferenceOptions(device="cpu"))
    summary = pseudo_label_dataset(checkpoint, data, second, options=options)
    # The summary counts what was written, class by class.
    written = read_dataset(second)
    counts = sum(
        np.bincount(written.read_label(s).ravel(), minlength=256) for s in written.samples()
    )
    classes = load_ontology("offroad6").classes
    assert summary.pixels_per_class == {c: int(counts[i]) for i, c in enumerate(classes)}
    assert summary.images == 5 and summary.excluded == 0
    assert summary.labelled_fraction == pytest.approx(1 - counts[IGNORE_INDEX] / counts.sum())
    digest = tree_digest(first)
    assert {k: v for k, v in digest.items() if k != "dataset.yaml"} == {
        k: v for k, v in tree_digest(second).items() if k != "dataset.yaml"
    }


def test_bad_input_exits_2_and_writes_nothing(tmp_path, source):
    from fewshot_seg.model import save_checkpoint

    data, checkpoint = source
    out = tmp_path / "out"
    assert_one_line_error(
        run_cli("pseudo-label", checkpoint, data, "--out", out, "--threshold", "1.5"),
        "--threshold",
        "0..1",
    )
    assert_one_line_error(
        run_cli("pseudo-label", checkpoint, data, "--out", out, "--exclude", data),
        str(data), "every one of its 5 samples is excluded",
    )  # fmt: skip
    ours10 = load_ontology("ours10")
    other = save_checkpoint(
        tiny_model(ours10.num_classes), tmp_path / "ours10.safetensors", ontology=ours10
    )
    assert_one_line_error(
        run_cli("pseudo-label", other, data, "--out", out, "--device", "cpu"),
        str(other), "ontology ours10", "offroad6",
    )  # fmt: skip
    assert_one_line_error(
        run_cli("pseudo-label", checkpoint, data, "--out", data / "inside"), "input"
    )
    assert_one_line_error(
        run_cli("pseudo-label", checkpoint, tmp_path / "nothing", "--out", out),
        str(tmp_path / "nothing"),
    )
    assert not out.exists() and not (data / "inside").exists()
    out.mkdir()
    assert_one_line_error(run_cli("pseudo-label", checkpoint, data, "--out", out), str(out))
