"""The tables' statistics (the sample std over seeds, the paired difference to the GMM) and the curves' episode axis."""
import numpy as np
import pytest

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


def test_each_evaluation_is_placed_at_the_training_episodes_ended_by_then(tmp_path):
    records = [{"kind": "baseline", "decisions": 0},
               {"kind": "eval", "decisions": 0, "success": 0.1},          # before any training record
               {"kind": "train", "decisions": 256, "episodes": 6},
               {"kind": "train", "decisions": 512, "episodes": 11},
               {"kind": "eval", "decisions": 512, "success": 0.5},
               {"kind": "train", "decisions": 768, "episodes": 67},
               {"kind": "eval", "decisions": 1000, "success": 0.9}]
    assert tables.episodes_at_evals(records) == [0, 11, 67]
    runs = [{"cfg": None, "summary": {"final": {"success": 0.9}}, "curve": [(0, 0.1), (512, 0.5), (1000, 0.9)],
             "curve_episodes": [0, 11, 67]}]
    path = tmp_path / "curves_episodes.png"
    tables.plot_curves(runs, path, lambda c: "Door Opening, RGB on", lambda c: "SAC-GMM", "t", "episodes",
                       lambda panel: [tables.PAPER_DOOR_CURVE])
    assert path.stat().st_size > 0
    with pytest.raises(ValueError, match="against must be 'decisions' or 'episodes', got 'steps'"):
        tables.plot_curves(runs, path, lambda c: "p", lambda c: "l", "t", "steps")
