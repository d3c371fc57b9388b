"""Demonstration validation, preprocessing, packing and npz round trips."""
import numpy as np
import pytest
from scipy.signal import savgol_filter

from sacgmm_jax.skill import trajectories as D


def _circle_demo(n, t_end=2.0, target=(1.0, -2.0)):
    t = np.linspace(0.0, t_end, n)
    pos = np.stack([np.cos(t), np.sin(t)], axis=1) + np.asarray(target) - [np.cos(t_end), np.sin(t_end)]
    return t, pos


def test_target_relative_velocities_padding_and_mask():
    t1, p1 = _circle_demo(201)
    t2, p2 = _circle_demo(101, target=(0.0, 0.0))
    demos = D.from_arrays([p1, p2], times=[t1, t2])
    assert demos.x.shape == (2, 201, 2)
    np.testing.assert_array_equal(demos.lengths, [201, 101])
    assert not demos.mask[1, 101:].any() and np.all(demos.x[1, 101:] == 0)
    np.testing.assert_allclose(demos.targets, [[1.0, -2.0], [0.0, 0.0]])
    np.testing.assert_allclose(demos.x[0, 200], 0.0, atol=1e-12)
    # Finite differences of (cos t, sin t): (-sin t, cos t), second order inside.
    want = np.stack([-np.sin(t1), np.cos(t1)], axis=1)
    np.testing.assert_allclose(demos.xdot[0, 1:-1], want[1:-1], atol=1e-4)
    x, v, m = demos.flat()
    assert x.shape == (402, 2) and m.sum() == 302


def test_subsampling_keeps_last_point_and_full_rate_velocities():
    t, p = _circle_demo(101)
    full = D.from_arrays([p], times=[t])
    sub = D.from_arrays([p], times=[t], subsample=7)
    idx = np.r_[np.arange(0, 101, 7), 100]
    np.testing.assert_allclose(sub.x[0], full.x[0, idx])
    np.testing.assert_allclose(sub.xdot[0], full.xdot[0, idx])
    np.testing.assert_allclose(sub.times[0], t[idx])


def test_savgol_matches_scipy_and_reduces_noise():
    rng = np.random.default_rng(0)
    t, p = _circle_demo(300)
    noisy = p + 0.01 * rng.normal(size=p.shape)
    np.testing.assert_allclose(D.savgol_smooth(noisy, 11, 3), savgol_filter(noisy, 11, 3, axis=0, mode="interp"),
                               atol=1e-12)
    smooth = D.from_arrays([noisy], times=[t], smooth_window=21, smooth_order=2, targets=p[-1])
    err_smooth = np.abs(smooth.x[0] + p[-1] - p).max()
    assert err_smooth < 0.5 * np.abs(noisy - p).max()
    moving_average = D.savgol_smooth(noisy, 5, 0)
    np.testing.assert_allclose(moving_average[10], noisy[8:13].mean(axis=0))


def test_npz_round_trip(tmp_path):
    t1, p1 = _circle_demo(50)
    t2, p2 = _circle_demo(30, target=(3.0, 3.0))
    demos = D.from_arrays([p1, p2], times=[t1, t2], subsample=3)
    path = tmp_path / "demos.npz"
    D.save_npz(path, demos)
    back = D.load_npz(path)
    for name in ("x", "xdot", "times", "mask", "targets"):
        np.testing.assert_allclose(getattr(back, name), getattr(demos, name), atol=1e-12, err_msg=name)


def test_lasa_loader_and_split():
    demos = D.load_lasa("Angle", indices=(0, 4), subsample=10)
    assert demos.x.shape == (2, 101, 2) and demos.mask.all()
    np.testing.assert_allclose(demos.x[:, -1], 0.0)  # LASA targets are the origin
    speed = np.linalg.norm(demos.xdot, axis=-1)
    assert 10.0 < speed.mean() < 100.0  # mm/s
    assert demos.select([1]).x.shape == (1, 101, 2)
    assert len(D.LASA_SHAPES) == 26 and not any(n.startswith("Multi") for n in D.LASA_SHAPES)


@pytest.mark.parametrize(
    "positions, kwargs, match",
    [
        ([np.zeros((5, 2)), np.zeros((5, 3))], {"dt": 0.1}, "demo 1: positions have dimension 3, expected 2"),
        ([np.zeros((5, 2))], {"dt": 0.1, "dim": 3}, "demo 0: positions have dimension 2, expected 3"),
        ([np.zeros((5, 2)), np.zeros(5)], {"dt": 0.1}, r"demo 1: positions must be a 2-D \(T, d\) array"),
        ([np.zeros((5, 2)), np.zeros((1, 2))], {"dt": 0.1}, "demo 1: positions needs at least 2 samples"),
        ([np.zeros((5, 2)), np.r_[np.zeros((3, 2)), [[np.nan, 0.0]]]], {"dt": 0.1},
         "demo 1: positions contain NaN or inf \\(first at sample 3\\)"),
        ([np.zeros((5, 2))], {}, "need dt or times"),
        ([np.zeros((5, 2))], {"times": [np.array([0.0, 1.0, 1.0, 2.0, 3.0])]}, "demo 0: time stamps"),
        ([np.zeros((5, 2))], {"dt": 0.1, "targets": np.zeros(3)}, "targets must have shape"),
        ([], {"dt": 0.1}, "no demonstrations"),
    ],
)
def test_bad_demos_raise_clear_errors(positions, kwargs, match):
    with pytest.raises(ValueError, match=match):
        D.from_arrays(positions, **kwargs)


def test_bad_velocities_and_lasa_name():
    with pytest.raises(ValueError, match="demo 0: velocities have dimension 3"):
        D.from_arrays([np.zeros((5, 2))], [np.zeros((5, 3))], dt=0.1)
    with pytest.raises(ValueError, match="demo 0: velocities contain NaN"):
        D.from_arrays([np.zeros((5, 2))], [np.full((5, 2), np.inf)], dt=0.1)
    with pytest.raises(ValueError, match="unknown LASA shape 'Circle'"):
        D.load_lasa("Circle")
    with pytest.raises(ValueError, match="window"):
        D.savgol_smooth(np.zeros((5, 2)), 4, 1)
