"""The tables' statistics: the sample std over seeds and the paired difference to the GMM."""
import numpy as np

from sacgmm_jax.experiment import tables


def _run(agent, success, diff):
    return {"summary": {"agent": agent, "final": {"success": success}, "paired": {"diff": diff}}}


def test_mean_and_sample_std_over_seeds():
    assert tables.mean_std([0.5, 0.7]) == f"60 ± {100 * np.std([0.5, 0.7], ddof=1):.0f}"   # 14, not 10
    assert tables.mean_std([0.42]) == "42 ± -"


def test_a_cell_gives_the_paired_difference_to_the_gmm():
    runs = [_run("sacgmm", 0.8, 0.5), _run("sacgmm", 0.6, 0.3), _run("sacgmm", 0.7, 0.4)]
    assert tables._stats(runs) == "70 ± 10% (n=3), vs GMM +40 ± 10"
    assert tables._stats([_run("gmm", 0.2, 0.0)]) == "20 ± -% (n=1)"       # the GMM against itself: no pair
    old = {"summary": {"agent": "sacgmm", "final": {"success": 0.5}}}       # a summary from before pairing
    assert tables._stats([old]) == "50 ± -% (n=1)"


def test_the_selected_view_scores_each_run_by_its_best_evaluated_policy():
    learned = {"summary": {"agent": "sacgmm", "final": {"success": 0.1}, "paired": {"diff": -0.8},
                           "selected": {"success": 0.9, "decisions": 4096}, "paired_selected": {"diff": 0.0}}}
    older = _run("sacgmm", 0.5, 0.1)                        # written before the selection existed
    gmm = _run("gmm", 0.9, 0.0)
    view = tables.selected_view([learned, older, gmm])
    assert [r["summary"]["final"]["success"] for r in view] == [0.9, 0.9]   # older left out, the GMM as it is
    assert tables._stats(view[:1]) == "90 ± -% (n=1), vs GMM +0 ± -"
    assert tables._stats([learned]) == "10 ± -% (n=1), vs GMM -80 ± -"    # the last policy's, unchanged
