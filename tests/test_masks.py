"""Masks: §IV-B2 dilation for precision on constructed masks, masks-file writing and reading,
pixel scores."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.clouds.dilation import (apply_dilation, degrade_edges, dilate_for_precision,
                                      dilation_precision_curve)
from vinedata.masks import masks_scan_ids, read_masks, read_probabilities, write_masks_file
from vinedata.scores import class_scores, confusion, precision, recall


def _bar(h=40, w=60, half_width=5, row=20):
    m = np.zeros((h, w), bool)
    m[row - half_width: row + half_width + 1, 5:55] = True
    return m


def test_dilation_keeps_band_of_cutoff_around_centre_line():
    m = _bar(half_width=5)  # an 11-px-wide bar: its skeleton is row 20
    for cutoff in (0, 1, 2, 3):
        d = dilate_for_precision(m, cutoff)
        col = d[:, 30]
        assert np.flatnonzero(col).tolist() == list(range(20 - cutoff, 20 + cutoff + 1))
        assert not (d & ~m).any()  # never outside the original mask
    # a cutoff wider than the bar gives back the mask
    assert (dilate_for_precision(m, 8)[:, 10:50] == m[:, 10:50]).all()


def test_dilation_empty_and_bad_input():
    assert not dilate_for_precision(np.zeros((5, 5), bool), 3).any()
    with pytest.raises(VineError, match="2-D"):
        dilate_for_precision(np.zeros((2, 5, 5), bool), 3)
    with pytest.raises(VineError, match=">= 0"):
        dilate_for_precision(np.zeros((5, 5), bool), -1)


def test_apply_dilation_marks_discarded_cane_unknown_and_keeps_other_classes():
    cls = np.zeros((40, 60), np.uint8)
    cls[_bar(half_width=5)] = F.CANE
    cls[35:, :] = F.CORDON
    out = apply_dilation(cls, 2)
    assert (out[18:23, 30] == F.CANE).all()
    assert (out[15:18, 30] == F.UNLABELLED).all() and (out[23:26, 30] == F.UNLABELLED).all()
    assert (out[35:] == F.CORDON).all() and (out[:10] == 0).all()


def test_dilation_raises_precision_of_edge_degraded_masks():
    rng = np.random.default_rng(0)
    truth = np.zeros((120, 160), np.uint8)
    for r, hw in ((20, 2), (50, 3), (80, 4), (105, 5)):
        truth[r - hw: r + hw + 1, 10:150] = F.CANE
    pred = np.where(degrade_edges(truth == F.CANE, rng), F.CANE, 0)
    p0 = precision(pred == F.CANE, truth == F.CANE)
    assert 0.5 < p0 < 0.85
    curve = dilation_precision_curve([pred], [truth], cutoffs=(1, 2, 3, 4, 5))
    p = [curve[k]["precision"]["mean"] for k in ("original", "1", "2", "3", "4", "5")]
    r = [curve[k]["recall"]["mean"] for k in ("original", "1", "2", "3", "4", "5")]
    assert p[0] == pytest.approx(p0)
    # errors sit at the edges: the narrower the band kept about the centre line, the more
    # precise it is, and the less it recalls
    assert p[1] > p[2] > p[3] > p[4] > p[5] > p[0] and p[3] > p[0] + 0.1
    assert r[1] < r[2] < r[3] < r[4] < r[5] <= r[0]


def test_masks_file_roundtrip_and_checks(tiny_h5, tmp_path):
    h, w = 32, 40
    rng = np.random.default_rng(1)
    m = {sid: {p: rng.integers(0, 6, (7, h, w), dtype=np.uint8) for p in F.PAIRS}
         for sid in ("scan000", "scan001")}
    probs = {"scan000": {"side": rng.random((7, 6, h, w)).astype(np.float32)}}
    out = write_masks_file(tmp_path / "m.h5", tiny_h5, m, {"model": "unet"},
                           probabilities=probs)
    assert masks_scan_ids(out) == ["scan000", "scan001"]
    assert (read_masks(out, "scan001", "down") == m["scan001"]["down"]).all()
    pr = read_probabilities(out, "scan000", "side")
    assert pr.dtype == np.float16 and pr.shape == (7, 6, h, w)
    assert read_probabilities(out, "scan001", "side") is None
    with h5py.File(out) as f:
        assert f.attrs[F.A_KIND] == "masks" and len(f.attrs[F.A_DATASET_SHA256]) == 64
        assert f.attrs[F.A_FORMAT] == F.FORMAT
    with pytest.raises(VineError, match="no masks for scan scan009 pair 'down'"):
        read_masks(out, "scan009", "down")
    # wrong size names the scan and pair; nothing is left behind
    bad = {"scan000": {"side": np.zeros((7, h + 1, w), np.uint8)}}
    with pytest.raises(VineError, match="scan scan000 pair side: shape"):
        write_masks_file(tmp_path / "bad.h5", tiny_h5, bad, {})
    assert not (tmp_path / "bad.h5").exists() and not list(tmp_path.glob(".bad.h5*"))
    with pytest.raises(VineError, match="exists"):
        write_masks_file(out, tiny_h5, m, {})
    with pytest.raises(VineError, match="not a masks file"):
        read_masks(tiny_h5, "scan000", "side")


def test_mask_scores_known_confusion(tmp_path, tiny_h5):
    """One cane column of a tiny scan predicted as background: cane recall drops by a quarter."""
    from vinedata.scores import mask_scores
    from vinedata.store import VineFile

    vf = VineFile(tiny_h5)
    masks = {}
    for sid in vf.scan_ids:
        masks[sid] = {}
        for pair in F.PAIRS:
            m = vf.scan(sid).truth_classes(pair).copy()
            m[:, : 32 - 4, 18] = F.BACKGROUND  # the cane stripe is columns 18-21 above the cordon
            masks[sid][pair] = m
    out = tmp_path / "m.h5"
    write_masks_file(out, tiny_h5, masks, params={})
    s = mask_scores(tiny_h5, out)
    assert s["cane"]["precision"] == 1.0
    assert abs(s["cane"]["recall"] - 0.75) < 1e-12
    assert s["cordon"]["f1"] == 1.0 and np.isnan(s["sign"]["f1"])
    assert abs(s["macro"]["f1"] - np.nanmean([s[c]["f1"] for c in F.CLASSES])) < 1e-12


def test_class_scores_of_a_known_confusion():
    """Six cane pixels, two predicted as cordon; one background predicted as cane; no post,
    leaf or sign anywhere (NaN, left out of the macro mean); 255 in either is not counted."""
    truth = np.array([1, 1, 1, 1, 1, 1, 0, 0, 0, 2, 255, 1], np.uint8)
    pred = np.array([1, 1, 1, 1, 2, 2, 0, 0, 1, 2, 1, 255], np.uint8)
    conf = confusion(truth, pred)
    assert conf.sum() == 10 and conf[F.CANE, F.CORDON] == 2 and conf[F.BACKGROUND, F.CANE] == 1
    s = class_scores(conf)
    assert s["cane"]["precision"] == pytest.approx(4 / 5) and s["cane"]["recall"] == pytest.approx(4 / 6)
    assert s["cane"]["f1"] == pytest.approx(2 * 4 / (5 + 6)) and s["cane"]["pixels"] == 6
    assert s["cordon"]["precision"] == pytest.approx(1 / 3) and s["cordon"]["recall"] == 1.0
    assert s["background"]["f1"] == pytest.approx(2 * 2 / (2 + 3))
    assert all(np.isnan(s[c]["f1"]) and np.isnan(s[c]["precision"]) for c in ("post", "leaf", "sign"))
    assert s["macro"]["f1"] == pytest.approx(np.mean([s[c]["f1"] for c in ("background", "cane", "cordon")]))
    # predicted but never true: precision 0, recall NaN, F1 0 (it counts in the macro mean)
    s = class_scores(confusion(np.array([0, 0]), np.array([0, 3])))
    assert s["post"]["precision"] == 0.0 and np.isnan(s["post"]["recall"]) and s["post"]["f1"] == 0.0
    assert s["macro"]["f1"] == pytest.approx((2 / 3 + 0.0) / 2)
    empty = class_scores(np.zeros((6, 6), np.int64))
    assert np.isnan(empty["macro"]["f1"]) and empty["cane"]["pixels"] == 0
    assert precision([1, 1, 0], [1, 0, 0]) == 0.5 and recall([1, 1, 0], [1, 0, 1]) == 0.5
    assert np.isnan(precision([0, 0], [1, 1])) and np.isnan(recall([1, 1], [0, 0]))

