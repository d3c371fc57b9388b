"""Demo files (refine/demo_file.py): round trips of the lever's expert demos, resampling onto the
control grid, the forward-difference velocities, and one clear error per way a file can be wrong."""
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import envs
from envs.expert_demos import collect_demos
from sacgmm_jax.refine import demo_file as F
from sacgmm_jax.skill import trajectories

DT = 1.0 / 30.0


def _builtin(cache_dir):
    """(config, env, demos): 5 lever demos by the built-in path of `train.py --env lever`."""
    import train
    from sacgmm_jax.experiment import run as run_lib

    common = ["--env", "lever", "--set", "skill.n_demos=5", "--set", f"cache_dir={cache_dir}"]
    cfg, _ = train.parse(common)
    env = envs.make(cfg.env, **cfg.env_overrides())
    return common, cfg, env, run_lib.load_demos(env, cfg)


@pytest.fixture(scope="module")
def builtin(tmp_path_factory):
    return _builtin(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def lever(builtin):
    """(demos, ctrl_dt): 5 expert demos of the lever (one MJX compile, shared by the module)."""
    _, _, env, demos = builtin
    return demos, env.config.ctrl_dt


def test_the_builtin_path_collects_the_experts_demos(builtin):
    _, cfg, env, demos = builtin
    _same(demos, collect_demos(env, jax.random.key(cfg.skill.demo_seed), 5))   # the same compiled program


def _same(a: dict, b: dict) -> None:
    assert set(a) == set(b) == {"pose", "velocity", "length", "target"}
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("suffix", ["npz", "csv"])
@pytest.mark.parametrize("velocity", [True, False], ids=["with_velocity", "velocity_from_positions"])
def test_expert_demos_round_trip(lever, tmp_path, suffix, velocity):
    demos, dt = lever
    assert len(set(demos["length"].tolist())) > 1   # different lengths, so the padding is exercised
    path = tmp_path / f"demos.{suffix}"
    F.save_demo_file(path, demos, dt, velocity=velocity)
    _same(F.load_demo_file(path, ctrl_dt=dt), demos)


def test_velocities_from_positions_are_forward_differences(lever, tmp_path):
    demos, dt = lever
    path = tmp_path / "demos.npz"
    F.save_demo_file(path, demos, dt, velocity=False)
    with np.load(path) as f:
        assert not any(k.startswith("velocity") for k in f.files)
    back = F.load_demo_file(path, ctrl_dt=dt)
    for i, n in enumerate(back["length"]):
        p = back["pose"][i, :n]
        np.testing.assert_array_equal(back["velocity"][i, :n - 1], np.diff(p, axis=0) / dt)
        np.testing.assert_array_equal(back["velocity"][i, n - 1:], 0.0)   # last pose and padding
        np.testing.assert_array_equal(back["pose"][i, n:], np.broadcast_to(p[-1], back["pose"][i, n:].shape))


def test_recorded_at_twice_the_rate_loads_to_the_same_poses(lever, tmp_path):
    demos, dt = lever
    arrays = {"target": demos["target"]}
    for i, n in enumerate(demos["length"]):
        p = demos["pose"][i, :n].astype(np.float64)
        fine = np.empty((2 * n - 1, 3))
        fine[0::2], fine[1::2] = p, 0.5 * (p[1:] + p[:-1])
        arrays[f"pose_{i}"] = fine
        arrays[f"time_{i}"] = 1234.5 + 0.5 * dt * np.arange(2 * n - 1)   # a clock that does not start at 0
    path = tmp_path / "fast.npz"
    np.savez(path, **arrays)
    back = F.load_demo_file(path, ctrl_dt=dt)
    np.testing.assert_array_equal(back["length"], demos["length"])
    np.testing.assert_allclose(back["pose"], demos["pose"], atol=1e-6)
    np.testing.assert_allclose(back["velocity"], demos["velocity"], atol=1e-4)
    np.testing.assert_array_equal(back["target"], demos["target"])


def _curve(t):
    """A smooth 3-D path ending at (0.4, 0.1, 0.2) + (0.05, 0, 0) at t = 2 s."""
    s = np.clip(t / 2.0, 0.0, 1.0)[:, None]
    start, end = np.array([0.6, -0.1, 0.3]), np.array([0.45, 0.1, 0.2])
    return end + (start - end) * (1 - s) ** 2 + 0.01 * np.sin(3 * np.pi * s) * [0, 0, 1]


def test_other_rate_is_linearly_resampled_onto_the_control_grid(tmp_path):
    rng = np.random.default_rng(0)
    t = np.cumsum(np.r_[0.0, 0.01 + 0.002 * rng.uniform(-1, 1, 199)])   # about 100 Hz with jitter
    t = t * (1.99 / t[-1])                                             # 1.99 s: not a multiple of DT
    path = tmp_path / "jitter.npz"
    np.savez(path, time_0=t, pose_0=_curve(t), target_0=np.array([0.4, 0.1, 0.2]))
    back = F.load_demo_file(path, ctrl_dt=DT)
    n = int(np.ceil(1.99 / DT)) + 1
    assert back["length"].tolist() == [n] and back["pose"].shape == (1, n, 3)
    grid = DT * np.arange(n)
    want = np.stack([np.interp(grid, t, _curve(t)[:, j]) for j in range(3)], axis=1)
    np.testing.assert_allclose(back["pose"][0], want, atol=1e-6)
    np.testing.assert_allclose(back["pose"][0, :-1], _curve(grid[:-1]), atol=2e-5)   # linear interpolation error
    np.testing.assert_allclose(back["pose"][0, -1], _curve(t)[-1], atol=1e-7)         # ends at the recorded end
    np.testing.assert_array_equal(back["velocity"][0, :-1], np.diff(back["pose"][0], axis=0) / DT)


def test_given_velocities_are_resampled_and_smoothing_is_savgol(tmp_path):
    t = np.linspace(0.0, 2.0, 121)   # 60 Hz
    pose = _curve(t)
    vel = np.gradient(pose, t, axis=0)
    path = tmp_path / "vel.npz"
    np.savez(path, time_0=t, pose_0=pose, velocity_0=vel, target=np.array([0.4, 0.1, 0.2]))
    back = F.load_demo_file(path, ctrl_dt=DT)
    grid = DT * np.arange(61)
    want = np.stack([np.interp(grid, t, vel[:, j]) for j in range(3)], axis=1)
    np.testing.assert_allclose(back["velocity"][0], want, atol=1e-6)
    noisy = _curve(grid) + 0.002 * np.random.default_rng(1).normal(size=(61, 3))
    path = tmp_path / "noisy.csv"
    F.save_demo_file(path, {"pose": noisy[None], "velocity": np.zeros((1, 61, 3)), "length": np.array([61]),
                            "target": np.array([[0.4, 0.1, 0.2]])}, DT, velocity=False)
    smooth = F.load_demo_file(path, ctrl_dt=DT, smooth_window=9, smooth_order=2)
    want = trajectories.savgol_smooth(noisy, 9, 2).astype(np.float32)
    np.testing.assert_array_equal(smooth["pose"][0], want)
    np.testing.assert_array_equal(smooth["velocity"][0, :-1], np.diff(want, axis=0) / DT)
    assert np.abs(smooth["pose"][0] - _curve(grid)).mean() < 0.6 * np.abs(noisy - _curve(grid)).mean()


def test_target_forms_and_csv_columns_in_any_order(tmp_path):
    t = DT * np.arange(20)
    p0, p1 = _curve(t * 2 / t[-1]), _curve(t[:15] * 2 / t[14])
    goal = np.array([0.4, 0.1, 0.2])
    np.savez(tmp_path / "shared.npz", time_0=t, pose_0=p0, time_1=t[:15], pose_1=p1, target=goal)
    np.savez(tmp_path / "rows.npz", time_0=t, pose_0=p0, time_1=t[:15], pose_1=p1, target=np.stack([goal, goal]))
    a = F.load_demo_file(tmp_path / "shared.npz", ctrl_dt=DT)
    b = F.load_demo_file(tmp_path / "rows.npz", ctrl_dt=DT)
    _same(a, b)
    assert a["length"].tolist() == [20, 15]
    lines = ["# exported by hand", "target_z,z,y,x,t,demo,target_y,target_x"]
    for i, (tt, p) in enumerate([(t, p0), (t[:15], p1)]):
        lines += [",".join([repr(float(x)) for x in (goal[2], q[2], q[1], q[0], s)] + [str(i + 7)]
                           + [repr(float(x)) for x in (goal[1], goal[0])]) for s, q in zip(tt, p)]
    (tmp_path / "shuffled.csv").write_text("\n".join(lines) + "\n\n")
    _same(F.load_demo_file(tmp_path / "shuffled.csv", ctrl_dt=DT), a)


# -- bad files ------------------------------------------------------------------------------------

def _good(n_demos=2, T=30):
    """Valid npz arrays: straight lines ending 5 cm from the target."""
    arrays = {}
    for i in range(n_demos):
        goal = np.array([0.1 * i, 0.2, 0.3])
        s = np.linspace(0.0, 1.0, T)[:, None]
        arrays[f"time_{i}"] = DT * np.arange(T)
        arrays[f"pose_{i}"] = goal + [0.05, 0.0, 0.0] + (1 - s) * [0.2, -0.1, 0.15]
        arrays[f"target_{i}"] = goal
    return arrays


def _edit(**changes):
    def make():
        a = _good()
        for k, v in changes.items():
            if v is None:
                del a[k]
            else:
                a[k] = v(a[k]) if callable(v) else v
        return a
    return make


def _set(index, value):
    def f(a):
        a = np.array(a, np.float64)
        a[index] = value
        return a
    return f


NPZ_CASES = {
    "wrong_pose_dim": (_edit(pose_1=lambda p: p[:, :2]), r"demo 1: pose_1 has shape \(30, 2\), expected \(T, 3\)"),
    "wrong_target_dim": (_edit(target_1=lambda g: g[:2]), r"demo 1: target_1 has shape \(2,\), expected \(3,\)"),
    "wrong_velocity_dim": (_edit(velocity_0=np.zeros((30, 4))),
                           r"demo 0: velocity_0 has shape \(30, 4\), expected \(T, 3\)"),
    "time_2d": (_edit(time_0=lambda t: t[:, None]), r"demo 0: time_0 has shape \(30, 1\), expected \(T,\)"),
    "nan_pose": (_edit(pose_1=_set((7, 1), np.nan)),
                 r"demo 1: pose_1 is NaN or inf at sample 7: \[0\.301724, nan, 0\.413793\]"),
    "inf_time": (_edit(time_0=_set(3, np.inf)), r"demo 0: time_0 is NaN or inf at sample 3: inf"),
    "nan_velocity": (_edit(velocity_1=np.where(np.arange(30)[:, None] == 4, np.nan, np.zeros((30, 3)))),
                     r"demo 1: velocity_1 is NaN or inf at sample 4"),
    "nan_target": (_edit(target_0=_set(2, np.nan)), r"demo 0: target_0 is NaN or inf: \[0, 0\.2, nan\]"),
    "too_few_points": (_edit(time_1=lambda t: t[:5], pose_1=lambda p: p[-5:]),
                       r"demo 1: 0\.1333 s long, 5 control steps .* need at least min_points=10"),
    "one_sample": (_edit(time_1=lambda t: t[:1], pose_1=lambda p: p[-1:]), r"demo 1: 1 sample\(s\), need at least 2"),
    "time_not_increasing": (_edit(time_1=_set(5, 4 * DT)),
                            r"demo 1: time_1 is not strictly increasing at sample 5: 0\.1333.* s after 0\.1333.* s"),
    "time_backwards": (_edit(time_0=lambda t: t[::-1]), r"demo 0: time_0 is not strictly increasing at sample 1"),
    "far_from_target": (_edit(target_1=lambda g: g + [0.0, 0.5, 0.0]),
                        r"demo 1: ends 0\.5025 m from its target, more than goal_tolerance=0\.15 \(last pose \["),
    "time_pose_lengths": (_edit(time_1=lambda t: t[:29]), r"demo 1: time_1 has 29 samples but pose_1 has 30"),
    "velocity_pose_lengths": (_edit(velocity_0=np.zeros((31, 3))),
                              r"demo 0: velocity_0 has 31 samples but pose_0 has 30"),
    "target_missing": (_edit(target_1=None), r"demo 1: no target \(give target_1, or one 'target' array \(n, 3\)\)"),
    "pose_missing": (_edit(pose_1=None),
                     r"demo 1: no pose_1 array \(demos are numbered 0\.\.1\); it has \['target_1', 'time_1'\]"),
    "time_missing": (_edit(time_0=None), r"demo 0: no time_0 array"),
    "numbering_gap": (lambda: _good(1) | {k.replace("_1", "_2"): v for k, v in _good().items() if k.endswith("_1")},
                      r"demo 1: no pose_1 array \(demos are numbered 0\.\.2\)"),
    "both_target_forms": (_edit(target=np.zeros((2, 3))), r"has both 'target' and \['target_0', 'target_1'\]"),
    "shared_target_rows": (lambda: {k: v for k, v in _good().items() if not k.startswith("target")}
                           | {"target": np.zeros((3, 3))}, r"'target' has shape \(3, 3\), expected \(2, 3\)"),
    "unknown_key": (_edit(poses_2=np.zeros((3, 3))), r"unexpected array\(s\) \['poses_2'\]"),
    "expert_cache_file": (lambda: {"pose": np.zeros((2, 5, 3)), "velocity": np.zeros((2, 5, 3)),
                                   "length": np.array([5, 5]), "target": np.zeros((2, 3))},
                          r"unexpected array\(s\) \['length', 'pose', 'velocity'\].*envs\.expert_demos\.load_demos"),
    "text_array": (_edit(pose_0=np.array(["a", "b"])), r"array 'pose_0' holds <U1 values, not real numbers"),
    "no_demos": (lambda: {}, r"no demos \(no pose_<i> arrays; keys: \[\]\)"),
}


@pytest.mark.parametrize("case", sorted(NPZ_CASES))
def test_bad_npz_file(tmp_path, case):
    make, match = NPZ_CASES[case]
    path = tmp_path / f"{case}.npz"
    np.savez(path, **make())
    with pytest.raises(F.DemoFileError, match=re.escape(str(path)) + ": " + match) as e:
        F.load_demo_file(path, ctrl_dt=DT)
    assert "\n" not in str(e.value) and isinstance(e.value, ValueError)


def _csv(rows=None, header="demo,t,x,y,z,target_x,target_y,target_z"):
    if rows is None:
        a, rows = _good(), []
        for i in range(2):
            g = a[f"target_{i}"]
            rows += [",".join([str(i)] + [repr(float(x)) for x in (t, *p, *g)])
                     for t, p in zip(a[f"time_{i}"], a[f"pose_{i}"])]
    return "\n".join([header, *rows]) + "\n"


def _csv_edit(line, fn):
    """The good CSV with its (1-based) line `line` passed through fn (fields -> fields)."""
    lines = _csv().splitlines()
    lines[line - 1] = ",".join(fn(lines[line - 1].split(",")))
    return "\n".join(lines) + "\n"


CSV_CASES = {
    "missing_z": (_csv(header="demo,t,x,y,target_x,target_y,target_z", rows=["0,0,1,2,3,4,5"]),
                  r"line 1: missing column\(s\) \['z'\]"),
    "unknown_column": (_csv(header="demo,t,x,y,z,w,target_x,target_y,target_z", rows=[]),
                       r"line 1: unexpected column\(s\) \['w'\]"),
    "no_target_columns": (_csv(header="demo,t,x,y,z", rows=["0,0,1,2,3"]), r"no target columns"),
    "partial_velocity": (_csv(header="demo,t,x,y,z,target_x,target_y,target_z,vx,vy", rows=[]),
                         r"line 1: columns \['vx', 'vy'\] without \['vz'\]"),
    "header_only": (_csv(rows=[]), r"no demos \(a header and no rows\)"),
    "empty": ("", r"no demos \(the file is empty\)"),
    "nan": (_csv_edit(10, lambda f: f[:3] + ["nan"] + f[4:]),
            r"demo 0: x/y/z is NaN or inf at line 10: \[0\.194828, nan, 0\.408621\]"),
    "not_a_number": (_csv_edit(12, lambda f: f[:4] + ["0.1.2"] + f[5:]),
                     r"line 12: demo 0: column 'z' holds '0\.1\.2', not a number"),
    "short_row": (_csv_edit(40, lambda f: f[:-1]), r"line 40: 7 fields, the header has 8"),
    "bad_demo_id": (_csv_edit(2, lambda f: ["first"] + f[1:]), r"line 2: demo id 'first' is not an integer"),
    "not_contiguous": (_csv_edit(45, lambda f: ["0"] + f[1:]), r"line 45: demo 0 continues after other demos' rows"),
    "target_changes": (_csv_edit(50, lambda f: f[:-1] + ["9.0"]),
                       r"demo 1: target \[0\.1, 0\.2, 9\] at line 50 differs from its first, \[0\.1, 0\.2, 0\.3\]"),
    "time_repeats": (_csv_edit(8, lambda f: f[:1] + [repr(5 * DT)] + f[2:]),
                     r"demo 0: t is not strictly increasing at line 8"),
    "far_from_target": (_csv(rows=_csv().splitlines()[1:31]).replace(",0.3\n", ",0.9\n"),
                        r"demo 0: ends 0\.6021 m from its target, more than goal_tolerance=0\.15"),
}


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_bad_csv_file(tmp_path, case):
    text, match = CSV_CASES[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text)
    with pytest.raises(F.DemoFileError, match=re.escape(str(path)) + ": " + match) as e:
        F.load_demo_file(path, ctrl_dt=DT)
    assert "\n" not in str(e.value)


def test_good_synthetic_files_load(tmp_path):
    """The bad cases above are edits of files that load."""
    np.savez(tmp_path / "good.npz", **_good())
    (tmp_path / "good.csv").write_text(_csv())
    _same(F.load_demo_file(tmp_path / "good.npz", ctrl_dt=DT), F.load_demo_file(tmp_path / "good.csv", ctrl_dt=DT))


def test_missing_unreadable_and_unknown_files(tmp_path):
    with pytest.raises(ValueError, match=r"nowhere\.npz: no such demo file"):
        F.load_demo_file(tmp_path / "nowhere.npz", ctrl_dt=DT)
    with pytest.raises(ValueError, match=r": not a file"):
        F.load_demo_file(tmp_path, ctrl_dt=DT)
    (tmp_path / "junk.npz").write_bytes(b"\x00\x01 not a zip archive")
    with pytest.raises(ValueError, match=r"junk\.npz: not a readable \.npz archive"):
        F.load_demo_file(tmp_path / "junk.npz", ctrl_dt=DT)
    (tmp_path / "cut.npz").write_bytes((lambda b: b[: len(b) // 2])(_npz_bytes(tmp_path)))
    with pytest.raises(ValueError, match=r"cut\.npz: not a readable \.npz archive"):
        F.load_demo_file(tmp_path / "cut.npz", ctrl_dt=DT)
    np.save(tmp_path / "one.npy", np.zeros(3))
    (tmp_path / "one.npy").rename(tmp_path / "one.npz")
    with pytest.raises(ValueError, match=r"one\.npz: holds a single \.npy array"):
        F.load_demo_file(tmp_path / "one.npz", ctrl_dt=DT)
    (tmp_path / "binary.csv").write_bytes(b"\xff\xfe\x00\x81\x00")
    with pytest.raises(ValueError, match=r"binary\.csv: not a readable CSV file"):
        F.load_demo_file(tmp_path / "binary.csv", ctrl_dt=DT)
    (tmp_path / "demos.txt").write_text("0,0,0\n")
    with pytest.raises(ValueError, match=r"demos\.txt: unknown demo file type '\.txt'; expected \.npz or \.csv"):
        F.load_demo_file(tmp_path / "demos.txt", ctrl_dt=DT)
    with pytest.raises(ValueError, match=r"ctrl_dt must be a positive finite number, got 0"):
        F.load_demo_file(tmp_path / "demos.txt", ctrl_dt=0)


def _npz_bytes(tmp_path):
    np.savez(tmp_path / "full.npz", **_good())
    return (tmp_path / "full.npz").read_bytes()


def test_a_saved_expert_file_through_train_demos_gives_the_builtin_skill(builtin, tmp_path):
    """5 lever demos saved from the expert and read back through `train.py --demos` are the
    built-in path's demos bit for bit, so the skill (whose cache key is a hash of the demos and
    the skill config) and the run are the same: the second fit is a cache hit."""
    import train
    from sacgmm_jax.experiment import caches, run as run_lib

    common, cfg, env, demos = builtin
    path = tmp_path / "lever_demos.npz"
    F.save_demo_file(path, demos, env.config.ctrl_dt, velocity=False)
    cfg_file, _ = train.parse([*common, "--demos", str(path)])
    assert cfg_file.demos == str(path) and cfg_file.demo_tolerance == 0.1   # the lever's layer
    from_file = run_lib.load_demos(env, cfg_file)
    _same(from_file, demos)
    key = jax.random.key(cfg.skill.demo_seed)
    cache = Path(cfg.cache_dir)
    skill = caches.fit_skill_cached(key, demos, cfg.skill, cache)
    skills = sorted(cache.glob("skill_*.npz"))
    again = caches.fit_skill_cached(key, from_file, cfg_file.skill, cfg_file.cache_dir)
    assert sorted(cache.glob("skill_*.npz")) == skills and len(skills) == 1
    for a, b in zip(jax.tree.leaves(skill), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    verdict = run_lib.skill_verdict(skill, from_file)
    assert verdict.startswith("skill: 3-component GMM from 5 demos") and "all sym(A_k) negative definite" in verdict
