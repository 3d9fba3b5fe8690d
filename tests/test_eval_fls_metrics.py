"""Document E's evaluation metrics on hand-made cases."""

import numpy as np

from sonarkit.eval.fls_metrics import auc, match_obstacles
from sonarkit.fls.interference import roc, threshold_at_fpr


def test_auc_of_an_interference_roc():
    scores = [0.9, 0.8, 0.7, 0.6, 0.5]
    truth = [True, False, True, False, False]
    fpr, tpr, _ = roc(scores, truth)
    np.testing.assert_allclose(tpr, [0, 0.5, 0.5, 1, 1, 1])
    np.testing.assert_allclose(fpr, [0, 0, 1 / 3, 1 / 3, 2 / 3, 1])
    assert abs(auc(fpr, tpr) - (0.5 * 1 / 3 + 1 * 2 / 3)) < 1e-12
    th, t, f = threshold_at_fpr(scores, truth, 0.0)
    assert (t, f) == (0.5, 0.0) and 0.8 < th < 0.9


def test_match_obstacles():
    pred = np.zeros((10, 10), int)
    pred[1:3, 1:3] = 1
    pred[6:8, 6:8] = 2
    t1 = np.zeros((10, 10), bool)
    t1[2:4, 2:4] = True
    t2 = np.zeros((10, 10), bool)
    t2[0, 9] = True
    found, correct = match_obstacles(pred, [t1, t2])
    assert found.tolist() == [True, False] and correct.tolist() == [True, False]


def test_pulse_by_contrast_counts_each_bin_and_the_filtered_figure():
    from sonarkit.eval.fls import pulse_by_contrast

    rows = [{"pulse": True, "pulse_found": True, "pulse_contrast_sigma": 0.5},
            {"pulse": True, "pulse_found": False, "pulse_contrast_sigma": 0.7},
            {"pulse": True, "pulse_found": True, "pulse_contrast_sigma": 3.0},
            {"pulse": True, "pulse_found": False, "pulse_contrast_sigma": 5.0},
            {"pulse": True, "pulse_found": True, "pulse_contrast_sigma": 20.0},
            {"pulse": True, "pulse_found": True, "pulse_contrast_sigma": None},     # an older set's truth
            {"pulse": False, "pulse_found": True, "pulse_contrast_sigma": None}]    # a false positive
    pc = pulse_by_contrast(rows, 3.0)
    by = {(b["lo"], b["hi"]): (b["n"], b["found"]) for b in pc["bins"]}
    assert by[(0.0, 1.0)] == (2, 1) and by[(2.0, 4.0)] == (1, 1) and by[(4.0, 8.0)] == (1, 0)
    assert by[(8.0, None)] == (1, 1) and by[(1.0, 2.0)] == (0, 0)
    d = pc["detectable"]
    assert (d["n"], d["found"], d["removed_faint"], d["unmeasured"]) == (3, 2, 2, 1)
    assert abs(d["detection"] - 2 / 3) < 1e-12
    assert pulse_by_contrast(rows, 0.0)["detectable"]["n"] == 5
    rows[0]["modem"] = rows[3]["modem"] = True
    pc = pulse_by_contrast(rows, 3.0)
    assert pc["with_modem"] == {"n": 2, "found": 1} and pc["without_modem"] == {"n": 4, "found": 3}
