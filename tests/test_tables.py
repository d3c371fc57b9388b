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
