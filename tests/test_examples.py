"""The examples in examples/ run, at a small size, and show what they say they show."""
import importlib.util
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    """Import examples/<name>.py by path (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def via_point():
    return _load("gmr_via_point").main(["--iters", "100"])


@pytest.fixture(scope="module")
def seds_lasa(tmp_path_factory):
    out = tmp_path_factory.mktemp("seds") / "field.png"
    argv = ["--grid", "20", "--eval-subsample", "20", "--settle", "5", "--out", str(out)]
    figures = _load("seds_lasa").main(argv)
    return figures, out


def test_via_point_is_reached(via_point):
    before, after = via_point["via_dist_before"], via_point["via_dist_after"]
    # The via-point sits 8 mm beside the path from start 0; every path gets there. Over seeds
    # 0-7 at this size (CPU, 2026-12-23): at least 15x closer, at most 0.71 mm away, ends within
    # 0.33 mm of the target.
    assert 6.0 < before[0] <= 8.0 + 1e-3 and before.min() > 3.0
    assert before.mean() / after.mean() >= 10.0
    assert after.max() < 1.5
    assert via_point["end_dist_after"].max() < 1.0  # the end-point term keeps the target
    # The component moved is the one whose own Adam run ends lowest.
    assert via_point["component"] == int(np.argmin(via_point["final_losses"]))


def test_via_point_gradient_and_vmap(via_point):
    grad = via_point["grad"]
    assert grad.shape == (4,) and np.all(np.isfinite(grad)) and np.linalg.norm(grad) > 1e-3
    assert np.all(np.isfinite(via_point["component_grad_norms"]))
    np.testing.assert_allclose(via_point["via_sq_vmap"], via_point["via_sq_loop"], rtol=1e-4, atol=1e-4)


def test_via_point_stability_verdicts(via_point):
    # SEDS is stable by construction; moving a joint mean adds an offset the check must see.
    assert via_point["stable_before"] and not via_point["stable_after"]


def test_seds_lasa_fit(seds_lasa):
    figures, _ = seds_lasa
    assert figures["stable"] and figures["max_sym_eig"] <= -0.1 * (1 - 1e-4)
    assert figures["loss"] < figures["init_loss"]
    # Measured on Angle at this size: RMSE 11.8 / 19.4 mm/s (rms demo speed 34.3; standing
    # still scores 34.3), DTW 3.7 / 4.8 mm per sample (fitted / held out).
    assert figures["rmse_fitted"] < 16.0 and figures["rmse_held_out"] < 26.0
    assert figures["dtw_fitted"] < 6.0 and figures["dtw_held_out"] < 8.0
    assert figures["settled_dist"].max() < 1.0


def test_seds_lasa_png(seds_lasa):
    figures, out = seds_lasa
    assert figures["out"] == str(out) and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(out)
    assert img.ndim == 3 and img.shape[0] >= 300 and img.shape[1] >= 300
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert img[..., :3].std() > 0.05 and len(colours) > 100  # not blank: lines, text, colour map
