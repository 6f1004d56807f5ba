"""The contact gate's figures beside copy-last-contact (issue 32): the change F1 against
hand-computed values, copy-last-contact's baseline, and the gate that a copying head cannot pass."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_feelworld.eval import evaluate as E
from lerobot_feelworld.eval import metrics as M


def test_change_f1_by_hand():
    prev = np.array([0, 0, 0, 1, 1, 1, 0, 0])
    true = np.array([0, 0, 1, 1, 1, 0, 0, 0])  # an onset at 2, a release at 5
    pred = np.array([0, 1, 1, 1, 0, 0, 0, 1])  # changes predicted at 1, 2, 4, 5, 7
    m = M.contact_change_f1(prev, true, pred)
    # true changes {2, 5}; predicted {1, 2, 4, 5, 7}: tp 2, fp 3, fn 0 -> F1 = 4 / 7
    assert (m["tp"], m["fp"], m["fn"]) == (2, 3, 0) and m["f1"] == pytest.approx(4 / 7)
    onset = M.contact_change_f1(prev, true, pred, "onset")  # frames with prev 0: {0, 1, 2, 6, 7}
    assert (onset["tp"], onset["fp"], onset["fn"]) == (1, 2, 0) and onset["f1"] == pytest.approx(0.5)
    release = M.contact_change_f1(prev, true, pred, "release")  # frames with prev 1: {3, 4, 5}
    assert (release["tp"], release["fp"], release["fn"]) == (1, 1, 0) and release["f1"] == pytest.approx(
        2 / 3
    )
    # Copying the last contact predicts no change: F1 0 where changes happen, undefined where none do.
    assert M.contact_change_f1(prev, true, prev)["f1"] == 0.0
    assert M.contact_change_f1(prev, prev, prev)["f1"] is None
    with pytest.raises(ValueError, match="kind"):
        M.contact_change_f1(prev, true, pred, "both")


def _episode(contact):
    return E.Episode(index=0, raw={}, contact=np.asarray(contact), slip=None)


def test_contact_baselines_copy_the_last_context_frame():
    """With n_context C, frame t (t >= C) is predicted from frames t-C..t-1: copy-last predicts
    c_{t-1}. A head that predicts the truth scores 1 at the changes, copying 0."""
    contact = np.array([0, 0, 0, 0, 1, 1, 1, 1, 0, 0])
    c = 3
    truth = [contact[c:]]
    out = E.contact_baselines([_episode(contact)], truth, c)
    copy = contact[c - 1 : -1]  # what copying predicts for frames 3..9
    want = M.binary_classification(contact[c:], copy)
    # frames 3..9 true [0 1 1 1 1 0 0], copied [0 0 1 1 1 1 0]: tp 3, fp 1, fn 1 -> F1 = 6 / 8
    assert (want["tp"], want["fp"], want["fn"]) == (3, 1, 1)
    assert out["copy_last"] == want and out["copy_last_f1"] == pytest.approx(0.75)
    assert out["changes"] == 2
    assert out["change_f1"] == 1.0 and out["change_copy_last_f1"] == 0.0
    assert out["onset_f1"] == 1.0 and out["release_f1"] == 1.0
    # A head that copies scores the baseline's own figures.
    copied = E.contact_baselines([_episode(contact)], [copy], c)
    assert copied["change_f1"] == copied["change_copy_last_f1"] == 0.0


def _result(model_pred, contact, c=3):
    contact = np.asarray(contact)
    con = {
        **M.binary_classification(contact[c:], model_pred),
        **E.contact_baselines([_episode(contact)], [model_pred], c),
    }
    return {"contact": con}


def test_a_copying_head_cannot_pass_the_contact_gate_and_a_predicting_one_does():
    contact = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0])
    c = 3
    copy = contact[c - 1 : -1]
    gate = E.contact_gate(_result(copy, contact))
    assert gate["pass"] is False and gate["change_f1"] == 0.0 and gate["change_copy_last_f1"] == 0.0
    assert gate["f1"] == gate["copy_last_f1"]  # the plain F1 alone would call the copy as good as a model
    assert E.contact_gate(_result(contact[c:], contact))["pass"] is True
    # Flipping the contact at every frame catches every change, but gives the plain F1 away: refused.
    flips = 1 - copy
    flipped = E.contact_gate(_result(flips, contact))
    assert flipped["change_f1"] > 0.0 and flipped["f1"] < flipped["copy_last_f1"] and flipped["pass"] is False
    # No change in the evaluated frames: not measured, and why.
    still = E.contact_gate(_result(np.zeros(9, int), np.zeros(12, int)))
    assert still["pass"] is None and "no contact change" in still["why"]
    assert E.contact_gate({"skipped": {"contact": "no labels"}}) == {
        "pass": None, "change_f1": None, "change_copy_last_f1": None, "f1": None, "copy_last_f1": None,
        "changes": None, "why": "no labels",
    }  # fmt: skip
