"""The batch rules of `fewshot select` on toy pools whose right answer is known by construction.

k-center greedy, TypiClust and k-means++ (BADGE's rule) over embeddings, the event windows
(one pick each), BADGE's gradient embedding of the Segmenter's last layer, and the
class-balanced entropy of the ``balanced`` rule.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fewshot_seg.select import coverage
from fewshot_seg.select.batch import BatchInputs, Event, choose_batch
from fewshot_seg.select.ranking import SelectConfig

S = 1_000_000_000  # ns per second


def _clusters(sizes: list[int], dim: int = 8, spread: float = 0.05, seed: int = 0):
    """Frames in separated clusters (centres 10 apart), and each frame's cluster."""
    rng = np.random.default_rng(seed)
    centres = 10.0 * np.eye(dim)[: len(sizes)]
    x = np.concatenate(
        [c + rng.normal(0, spread, (n, dim)) for c, n in zip(centres, sizes, strict=True)]
    )
    return x, np.repeat(np.arange(len(sizes)), sizes)


@pytest.mark.parametrize("sizes", [[5, 5, 5, 5], [40, 3, 12, 7, 1]])
def test_kcenter_picks_one_frame_from_each_separated_cluster(sizes):
    x, cluster = _clusters(sizes)
    picks = coverage.kcenter_greedy(x, len(sizes))
    assert sorted(cluster[picks]) == list(range(len(sizes)))


def test_kcenter_starts_from_given_centres_and_respects_eligibility():
    x, cluster = _clusters([10, 10, 10])
    # Cluster 0 is already covered (an event pick there): the two picks cover 1 and 2.
    picks = coverage.kcenter_greedy(x, 2, centres=x[:1])
    assert sorted(cluster[picks]) == [1, 2]
    eligible = cluster != 2
    picks = coverage.kcenter_greedy(x, 3, eligible=eligible)
    assert 2 not in cluster[picks] and len(picks) == 3


def test_kcenter_exclusion_is_applied_after_each_pick():
    x, _ = _clusters([6, 6])
    # Every pick makes its neighbour in index order ineligible (a stand-in for the time gap).
    picks = coverage.kcenter_greedy(
        x, 12, exclude=lambda i: np.isin(np.arange(len(x)), [i - 1, i + 1])
    )
    assert all(abs(a - b) != 1 for a in picks for b in picks)


def test_typiclust_takes_the_most_typical_frame_of_each_cluster_largest_first():
    rng = np.random.default_rng(1)
    dim = 4
    sizes = [30, 20, 10]
    parts, typical = [], []
    for k, n in enumerate(sizes):
        centre = 10.0 * np.eye(dim)[k]
        # A tight core of frames around the centre plus a frame far out on its fringe.
        core = centre + rng.normal(0, 0.05, (n - 1, dim))
        fringe = centre + np.r_[1.5, 1.5, 0, 0][np.newaxis] * (1 if k else -1)
        start = sum(sizes[:k])
        parts += [core, fringe]
        # The frame nearest the core's mean is the densest one.
        typical.append(start + int(np.argmin(np.linalg.norm(core - core.mean(0), axis=1))))
    x = np.concatenate(parts)
    picks = coverage.typiclust(x, 3, seed=0)
    cluster = np.repeat(np.arange(3), sizes)
    assert list(cluster[picks]) == [0, 1, 2]  # largest cluster first
    for pick, cluster_id in zip(picks, range(3), strict=True):
        members = np.flatnonzero(cluster == cluster_id)
        fringe = members[-1]
        assert pick != fringe  # never the outlier
        # Typicality is the inverse mean distance to the nearest neighbours: the picked frame
        # has the smallest mean distance in its cluster (within float rounding of a tie).
        d = np.linalg.norm(x[members][:, None] - x[members][None], axis=2)
        k = min(20, len(members) - 1)
        mean = np.sort(d, axis=1)[:, 1 : k + 1].mean(axis=1)
        assert mean[list(members).index(pick)] <= mean.min() + 1e-9


def test_typiclust_counts_chosen_frames_as_covered_and_goes_round_again():
    x, cluster = _clusters([10, 10, 10])
    picks = coverage.typiclust(x, 2, chosen=[0], seed=0)  # cluster 0 holds an event pick
    assert sorted(cluster[picks]) == [1, 2]
    # Cluster 2 ineligible: with a budget of 3 the third pick is a second one elsewhere.
    picks = coverage.typiclust(x, 3, eligible=cluster != 2, seed=0)
    assert 2 not in cluster[picks] and len(picks) == 3 and len(set(picks)) == 3


def test_time_strata_are_consecutive_stretches_of_equal_count_in_time():
    stamps = np.array([50, 10, 40, 20, 30, 60, 70])  # not in time order
    strata = coverage.time_strata(stamps, 3)
    by_time = strata[np.argsort(stamps)]
    assert list(by_time) == [0, 0, 0, 1, 1, 2, 2]  # sizes 3, 2, 2: differ by at most one
    assert list(coverage.time_strata(stamps, 20)) == list(np.argsort(np.argsort(stamps)))
    assert set(coverage.time_strata(stamps, 1)) == {0}


def test_stratified_takes_the_typical_frame_of_each_stretch_and_skips_covered_ones():
    # Six stretches of 10 frames in time. In each, eight frames on a ring of radius 0.5 about
    # the stretch's own scene, one on the scene itself and one a transient 7 away (a rock
    # popping into view). The frame on the scene is nearest to all the others (0.5 to each
    # ring frame against chords of 0.19 to 1.0 between them): the most typical by
    # construction.
    rng = np.random.default_rng(4)
    frames, stretches = 60, 6
    scene = 20.0 * rng.normal(size=(stretches, 3))
    angle = np.arange(8) * np.pi / 4
    offsets = np.zeros((10, 3))
    offsets[:8, :2] = 0.5 * np.c_[np.cos(angle), np.sin(angle)]
    offsets[9, 2] = 7.0
    offsets = np.roll(offsets, -5, axis=0)  # frame 3 on the scene, frame 4 the transient
    x = (scene[:, None, :] + offsets[None]).reshape(frames, 3)
    centre = np.arange(stretches) * 10 + 3
    order = rng.permutation(frames)  # the frames come in any order; the stamps say when
    stamps = (np.arange(frames) * S // 2)[order]
    xs = x[order]
    picks = coverage.stratified(xs, stretches, stamps=stamps)
    picked = sorted(order[picks])
    assert picked == sorted(centre)  # one per stretch, its typical frame, never the transient
    # An earlier pick (an event) in stretch 2 covers it: the budget goes to the other five.
    event = int(np.flatnonzero(order == 25)[0])
    more = coverage.stratified(xs, stretches - 1, stamps=stamps, chosen=[event])
    assert sorted(order[more]) == sorted(set(centre) - {23})
    # Without stamps the frames' own order is their time.
    assert sorted(coverage.stratified(x, stretches)) == sorted(centre)


def test_kmeans_plus_plus_spreads_over_clusters_and_starts_at_the_largest_gradient():
    x, cluster = _clusters([20, 20, 20, 20], spread=0.001)
    x[7] *= 1.01  # the largest norm (BADGE's first pick: the most uncertain frame), 0.1 out
    for seed in range(5):
        picks = coverage.kmeans_plus_plus(x, 4, seed=seed)
        assert picks[0] == 7
        # Within-cluster distances are <= 0.1 against 14 between clusters: a D^2 draw lands
        # in a new cluster with probability ~1 - 1e-4.
        assert sorted(cluster[picks]) == [0, 1, 2, 3]
    assert coverage.kmeans_plus_plus(x, 4, seed=3) == coverage.kmeans_plus_plus(x, 4, seed=3)


def _drive(frames: int = 100, rate_hz: float = 2.0):
    stamps = (np.arange(frames) * S / rate_hz).astype(np.int64)
    x, cluster = _clusters([frames // 4] * 4)
    return stamps, x, cluster


@pytest.mark.parametrize("method", ["typiclust", "kcenter", "badge", "stratified", "score"])
def test_events_get_one_pick_per_window_then_the_method_covers_the_rest(method):
    stamps, x, cluster = _drive()
    events = (Event("reverse", int(stamps[20])), Event("intervention", int(stamps[60])))
    rng = np.random.default_rng(0)
    inputs = BatchInputs(rng.uniform(0, 1, len(x)), x.astype(np.float32), x, stamps, events)
    config = SelectConfig(method=method, event_picks=True)
    picks, reasons = choose_batch(inputs, config=config, budget=6, min_gap_s=2.0)
    # The intervention first, at the frame closest before it; then the reverse's.
    assert picks[:2] == [60, 20] and reasons[:2] == ["intervention", "reverse"]
    seconds = stamps[picks] / S
    in_window = [
        ((seconds >= stamps[e] / S - 3.0) & (seconds <= stamps[e] / S)).sum() for e in (20, 60)
    ]
    assert in_window == [1, 1]  # one pick per window, whatever the rest's method
    assert np.diff(np.sort(seconds)).min() >= 2.0
    if method != "score":
        # The rest covers the other clusters (the drive's clusters are its quarters in time).
        assert set(cluster[picks]) == {0, 1, 2, 3}
        expected = {"typiclust": "typical", "kcenter": "coverage", "stratified": "stretch"}
        assert set(reasons[2:]) == {expected.get(method, "gradient")}


def test_without_event_picks_windows_get_no_pick_of_their_own():
    stamps, x, _ = _drive()
    events = (Event("reverse", int(stamps[20])),)
    inputs = BatchInputs(np.zeros(len(x)), x.astype(np.float32), None, stamps, events)
    config = SelectConfig(method="kcenter", event_picks=False)
    picks, reasons = choose_batch(inputs, config=config, budget=4, min_gap_s=0.0)
    assert "reverse" not in reasons and len(picks) == 4


def test_a_budget_smaller_than_the_events_takes_interventions_first():
    stamps, x, _ = _drive()
    events = tuple(Event("reverse", int(stamps[i])) for i in (10, 30, 50))
    events += (Event("intervention", int(stamps[80])),)
    inputs = BatchInputs(np.zeros(len(x)), x.astype(np.float32), None, stamps, events)
    picks, reasons = choose_batch(
        inputs, config=SelectConfig(method="typiclust", event_picks=True), budget=2, min_gap_s=0
    )
    assert reasons == ["intervention", "reverse"] and picks == [80, 10]


def test_badge_without_gradients_is_refused():
    stamps, x, _ = _drive()
    inputs = BatchInputs(np.zeros(len(x)), x.astype(np.float32), None, stamps, ())
    with pytest.raises(ValueError, match="gradient"):
        choose_batch(inputs, config=SelectConfig(method="badge"), budget=3, min_gap_s=0.0)


def _tiny_model():
    from fewshot_seg.model.segmenter import build_model

    torch.manual_seed(0)
    config = {
        "encoder": "vit_tiny_patch16_224",
        "encoder_kwargs": {"embed_dim": 32, "depth": 1, "num_heads": 2, "patch_size": 8},
        "image_size": [32, 32],
        "n_cls": 4,
        "decoder_layers": 1,
    }
    return build_model(config).eval()


def test_gradient_embeddings_are_each_images_own_last_layer_gradient():
    model = _tiny_model()
    x = torch.randn(3, 3, 24, 32)
    with torch.inference_mode():
        logits, embedding, gradients = model.forward_for_selection(x)
        plain_logits, plain_embedding = model.forward_with_embedding(x)
    torch.testing.assert_close(logits, plain_logits)
    torch.testing.assert_close(embedding, plain_embedding)
    assert gradients.shape == (3, 4 * model.decoder.d_model)
    # Reference: autograd of each image alone, through torch's own cross-entropy, with the
    # class embeddings as the leaf (computed here without the model's helper).
    for i in range(3):
        with torch.no_grad():
            tokens, grid = model.encode(model._pad_to_patch(x[i : i + 1]))
            feats, classes = model.decoder.features(tokens)
        classes = classes.clone().requires_grad_(True)
        masks = model.decoder.mask_norm(feats @ classes.transpose(1, 2))
        masks = masks.transpose(1, 2).reshape(1, 4, *grid)
        torch.nn.functional.cross_entropy(masks, masks.argmax(1).detach()).backward()
        torch.testing.assert_close(gradients[i], classes.grad.flatten(), rtol=1e-4, atol=1e-6)


def test_a_confident_prediction_has_a_smaller_gradient_than_an_unsure_one():
    model = _tiny_model()
    d = model.decoder.d_model
    classes = torch.nn.functional.normalize(torch.randn(1, 4, d), dim=-1)
    # Every patch feature equal to class 0's embedding: its product with class 0 is 1, the
    # others near 0 (confident after mask_norm); against a feature midway between two classes.
    confident = classes[:, :1].expand(1, 12, d)
    unsure = torch.nn.functional.normalize(classes[:, :1] + classes[:, 1:2], dim=-1)
    unsure = unsure.expand(1, 12, d)
    g_confident = model.decoder.class_gradients(confident, classes, (3, 4))
    g_unsure = model.decoder.class_gradients(unsure, classes, (3, 4))
    assert float(g_unsure.norm()) > 2 * float(g_confident.norm())


def test_layout_embedding_is_the_mean_probability_per_cell():
    from fewshot_seg.select.signals import layout_embedding

    # 1 image, 2 classes, 4x4 pixels: class 1 certain in the top-left 2x2 cell only.
    logits = torch.full((1, 2, 4, 4), -20.0)
    logits[0, 0] = 20.0
    logits[0, 1, :2, :2] = 40.0
    cells = layout_embedding(logits, grid=2).reshape(2, 2, 2)  # class, row, column
    torch.testing.assert_close(cells[1], torch.tensor([[1.0, 0.0], [0.0, 0.0]]), atol=1e-6, rtol=0)
    torch.testing.assert_close(cells.sum(0), torch.ones(2, 2))


def test_entropy_by_class_splits_the_entropy_by_the_predicted_class():
    from fewshot_seg.select.signals import entropy_by_class, prediction_signals, strided_softmax

    # 2 classes, 4x4 pixels. The top row (4 of 16 pixels) is a near 50/50 guess won by
    # class 1, the rest sure class 0: all the entropy (~1 per pixel after / ln 2) is class
    # 1's, over a quarter of the pixels.
    logits = torch.zeros(1, 2, 4, 4)
    logits[0, 0, 1:] = 40.0
    logits[0, 1, 0] = 1e-3
    softmax = strided_softmax(logits, stride=1)
    entropy, share = entropy_by_class(softmax)
    torch.testing.assert_close(share, torch.tensor([[0.75, 0.25]]))
    torch.testing.assert_close(entropy, torch.tensor([[0.0, 0.25]]), atol=1e-5, rtol=0)
    plain = prediction_signals(softmax, 0.5, [])["entropy"]
    torch.testing.assert_close(entropy.sum(1), plain, atol=1e-6, rtol=0)  # a row sums to it


def test_balanced_entropy_weighs_unsure_pixels_of_rare_classes_more():
    from fewshot_seg.select.signals import balanced_entropy

    # Two frames with the same plain entropy (0.1): frame 0 unsure on the common class
    # (90 % of the drive's pixels), frame 1 on the rare one (10 %).
    entropy = np.array([[0.1, 0.0], [0.0, 0.1]])
    share = np.array([[0.9, 0.1], [0.9, 0.1]])
    score = balanced_entropy(entropy, share)
    # w = 1 / (C f): 1 / 1.8 for the common class, 1 / 0.2 for the rare one.
    np.testing.assert_allclose(score, [0.1 / 1.8, 0.1 / 0.2], rtol=1e-6)
    # A class (almost) never predicted is weighed as if it held the floor's share.
    rare = balanced_entropy(np.array([[0.0, 0.01]]), np.array([[1.0, 0.0]]), floor=0.01)
    np.testing.assert_allclose(rare, [0.01 / (2 * 0.01)], rtol=1e-6)
    assert balanced_entropy(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0,)


def test_balanced_takes_each_stretchs_frame_most_unsure_of_rare_classes():
    # Four stretches of 25 frames (the drive's quarters, one cluster each). The balanced
    # entropy peaks at a known frame of each stretch, chosen without regard to typicality.
    stamps, x, cluster = _drive()
    value = np.zeros(len(x))
    peaks = [7, 31, 62, 90]
    value[peaks] = [0.5, 0.9, 0.4, 0.7]
    inputs = BatchInputs(np.zeros(len(x)), x.astype(np.float32), None, stamps, (), balanced=value)
    picks, reasons = choose_batch(
        inputs, config=SelectConfig(method="balanced"), budget=4, min_gap_s=2.0
    )
    assert sorted(picks) == peaks and set(reasons) == {"balanced-entropy"}
    assert sorted(cluster[picks]) == [0, 1, 2, 3]  # one per stretch: not the top four overall
    value[8] = 1.0  # a higher frame 0.5 s from the first peak, in the same stretch
    picks, _ = choose_batch(inputs, config=SelectConfig(method="balanced"), budget=4, min_gap_s=2.0)
    assert sorted(picks) == [8, 31, 62, 90]
    with pytest.raises(ValueError, match="balanced"):
        choose_batch(
            BatchInputs(np.zeros(len(x)), x.astype(np.float32), None, stamps, ()),
            config=SelectConfig(method="balanced"), budget=3, min_gap_s=0.0,
        )  # fmt: skip
