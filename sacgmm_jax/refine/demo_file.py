"""Demonstrations from a file: a researcher's own (teleoperated, kinesthetic) demos of an env's task.

`load_demo_file` reads a file, validates it, resamples every demo onto the env's control grid
and returns the same dict `envs.expert_demos.collect_demos` gives, so the skill is fitted to it
unchanged (`skill_fit.fit_skill`): pose (n, T, dim) float32, velocity (n, T, dim) float32,
length (n,) int64, target (n, dim) float32, each demo padded to the longest with its last pose
and zero velocity. `save_demo_file` writes that dict back in the file format below, so expert
demos can be exported, inspected and edited; reading such a file gives the dict back unchanged.

File format (one file, several demos; demos may differ in length):

  .npz, per demo i = 0..n-1 (no gaps):
    time_<i>      (T_i,)      time stamps in seconds, strictly increasing, any start
    pose_<i>      (T_i, dim)  the robot pose the env observes (obs["pose"]), world frame, metres
    velocity_<i>  (T_i, dim)  optional: velocities (m/s) at those stamps
    target_<i>    (dim,)      the target pose the demo was recorded against (world frame)
  with the targets alternatively as one array `target` (n, dim), or (dim,) when every demo
  shares one target (not both forms). No other keys.

  .csv, a header row then one row per sample, rows of a demo contiguous and in time order
  (lines starting with '#' and blank lines are skipped):
    demo, t, x, y, z, target_x, target_y, target_z[, vx, vy, vz]
  in any column order; `demo` an integer id (demos keep file order), the target repeated on
  every row of its demo. Axis names are x, y, z (the first `dim` of them) for dim <= 3, else
  x0, x1, ... (target_x0, ..., vx0, ...).

A demo runs from its start to the pose where the task is done (as an expert demo runs from
reset to the successful step): its last pose must lie within `goal_tolerance` of its target.

Resampling: the skill is fitted per control step, so each demo is put on the grid
t_0 + k ctrl_dt, k = 0..ceil((t_end - t_0) / ctrl_dt), by linear interpolation of positions
(and of given velocities) per axis. Past the last stamp the final recorded sample is held, so
every resampled demo ends at its recorded final pose. Stamps already on that grid (to 1e-6 of a
step) are taken as they are, without interpolation.

Velocities, where the file has none: forward differences of the resampled positions divided
by ctrl_dt, zero at the last pose - the convention of the env's expert demos. Optionally the
positions are first smoothed with `trajectories.savgol_smooth` (smooth_window / smooth_order),
which also smooths given velocities; the smoothed positions are what is returned.

Every defect of a file is a `DemoFileError` (a ValueError) with a one-line message naming the
file, the demo and the offending value; nothing is returned from a file with a bad demo.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sacgmm_jax.refine import skill_fit
from sacgmm_jax.skill import trajectories

# Defaults. The expert demos end 2 cm (peg: the insertion depth), 6 cm (lever: the slide) and
# 11 cm (door: the handle's swing) from their targets, and start at least 9, 23 and 19 cm away,
# so a per-env tolerance between the two (peg 0.05, lever 0.1, door 0.15) also rejects a demo
# that stopped short; the default admits every env's finished demos.
GOAL_TOLERANCE = 0.15  # metres
MIN_POINTS = 10        # control steps; the expert demos have about 30 (peg) to 90 (lever)
_GRID_TOL = 1e-6       # stamps within this fraction of a step of the grid count as on it
_NPZ_KEY = re.compile(r"(time|pose|velocity|target)_(0|[1-9][0-9]*)")


class DemoFileError(ValueError):
    """A demo file that cannot be used: missing, unreadable or holding a bad demo."""


@dataclasses.dataclass
class _Demo:
    """One demo as read from a file, before validation."""

    label: str                       # how messages name the demo: "demo 3"
    time: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray | None
    target: np.ndarray | None
    names: dict[str, str]            # field -> its name in the file: "pose" -> "pose_3"
    where: Callable[[int], str]      # sample index -> where it is in the file: "sample 7"


def axis_names(dim: int) -> tuple[str, ...]:
    """The CSV's coordinate names: x, y, z (the first dim) for dim <= 3, else x0, x1, ..."""
    return tuple("xyz"[:dim]) if dim <= 3 else tuple(f"x{j}" for j in range(dim))


def load_demo_file(
    path: str | Path,
    *,
    ctrl_dt: float,
    dim: int = 3,
    goal_tolerance: float = GOAL_TOLERANCE,
    min_points: int = MIN_POINTS,
    smooth_window: int | None = None,
    smooth_order: int = 2,
) -> dict[str, np.ndarray]:
    """Read, validate and resample the demos of a .npz or .csv file (format: module docstring).

    ctrl_dt: the env's control period (s), the grid the demos are resampled onto.
    dim: the pose dimension the env uses. goal_tolerance: the largest distance (m) of a
    demo's last pose from its target. min_points: the fewest control steps a resampled demo
    may have. smooth_window / smooth_order: optional Savitzky-Golay smoothing of positions.

    Returns the dict of `envs.expert_demos.collect_demos`: pose (n, T, dim) and velocity
    (n, T, dim) float32, length (n,) int64, target (n, dim) float32, padded with each demo's
    last pose and zero velocity. Raises `DemoFileError` (a ValueError) on any defect.
    """
    ctrl_dt = _positive("ctrl_dt", ctrl_dt)
    goal_tolerance = _positive("goal_tolerance", goal_tolerance)
    if not (int(dim) == dim >= 1 and int(min_points) == min_points >= 2):
        raise ValueError(f"need an integer dim >= 1 and min_points >= 2, got dim={dim!r}, min_points={min_points!r}")
    dim, min_points = int(dim), int(min_points)
    path = Path(path)
    if not path.exists():
        raise DemoFileError(f"{path}: no such demo file")
    if not path.is_file():
        raise DemoFileError(f"{path}: not a file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        demos = _read_npz(path, dim)
    elif suffix == ".csv":
        demos = _read_csv(path, dim)
    else:
        raise DemoFileError(f"{path}: unknown demo file type {path.suffix!r}; expected .npz or .csv")

    poses, velocities = [], []
    for d in demos:
        _validate(path, d, dim, goal_tolerance)
        p, v = _resample(path, d, ctrl_dt, min_points, smooth_window, smooth_order)
        poses.append(p)
        velocities.append(v)
    out = _pad(poses, velocities, np.stack([d.target for d in demos]))
    skill_fit.check_demos(out, dim)   # what the fit requires, so a load never hands on less
    return out


def save_demo_file(path: str | Path, demos: dict, ctrl_dt: float, *, velocity: bool = True) -> None:
    """Write a demos dict (as from `collect_demos` or `load_demo_file`) as a .npz or .csv demo file.

    Demo i's samples are its first length[i] entries, stamped k * ctrl_dt; velocity=False
    leaves velocities out (a reader then takes forward differences of the positions).
    """
    path = Path(path)
    ctrl_dt = _positive("ctrl_dt", ctrl_dt)
    pose = np.asarray(demos.get("pose"))
    if pose.ndim != 3:
        raise ValueError(f"demos['pose'] must have shape (n, T, dim), got {pose.shape}")
    skill_fit.check_demos(demos, pose.shape[-1])
    vel, length, target = (np.asarray(demos[k]) for k in ("velocity", "length", "target"))
    times = [ctrl_dt * np.arange(int(n), dtype=np.float64) for n in length]
    suffix = path.suffix.lower()
    if suffix == ".npz":
        arrays = {}
        for i, n in enumerate(length):
            arrays[f"time_{i}"] = times[i]
            arrays[f"pose_{i}"] = pose[i, :n]
            if velocity:
                arrays[f"velocity_{i}"] = vel[i, :n]
            arrays[f"target_{i}"] = target[i]
        with open(path, "wb") as f:   # a file object, so np.savez appends no second suffix
            np.savez(f, **arrays)
    elif suffix == ".csv":
        axes = axis_names(pose.shape[-1])
        header = ["demo", "t", *axes, *(f"target_{a}" for a in axes)] + ([f"v{a}" for a in axes] if velocity else [])
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for i, n in enumerate(length):
                for k in range(int(n)):
                    row = [i, repr(float(times[i][k]))] + [repr(float(x)) for x in pose[i, k]]
                    row += [repr(float(x)) for x in target[i]]
                    if velocity:
                        row += [repr(float(x)) for x in vel[i, k]]
                    w.writerow(row)
    else:
        raise ValueError(f"{path}: unknown demo file type {path.suffix!r}; expected .npz or .csv")


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _reason(e: Exception) -> str:
    return f"{type(e).__name__}: " + " ".join(str(e).split())


# -- reading ------------------------------------------------------------------------------------

def _numeric(path: Path, key: str, a: np.ndarray) -> np.ndarray:
    if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool) or np.iscomplexobj(a):
        raise DemoFileError(f"{path}: array {key!r} holds {a.dtype} values, not real numbers")
    return np.asarray(a, np.float64)


def _read_npz(path: Path, dim: int) -> list[_Demo]:
    try:
        f = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise DemoFileError(f"{path}: not a readable .npz archive ({_reason(e)})") from None
    if not isinstance(f, np.lib.npyio.NpzFile):
        raise DemoFileError(f"{path}: holds a single .npy array, not an .npz archive of demos")
    with f:
        arrays = {}
        for key in f.files:
            try:
                arrays[key] = f[key]
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
                raise DemoFileError(f"{path}: array {key!r} is unreadable ({_reason(e)})") from None

    per_demo: dict[int, dict[str, np.ndarray]] = {}
    unknown = []
    for key, a in arrays.items():
        m = _NPZ_KEY.fullmatch(key)
        if m:
            per_demo.setdefault(int(m.group(2)), {})[m.group(1)] = _numeric(path, key, a)
        elif key != "target":
            unknown.append(key)
    if unknown:
        hint = (" (an expert-demos cache file: read it with envs.expert_demos.load_demos)"
                if {"pose", "length"} <= set(arrays) else "")
        raise DemoFileError(
            f"{path}: unexpected array(s) {sorted(unknown)}; a demo file holds time_<i>, pose_<i>, "
            f"velocity_<i> (optional), target_<i> or target{hint}"
        )
    if not per_demo:
        raise DemoFileError(f"{path}: no demos (no pose_<i> arrays; keys: {sorted(arrays)})")
    n = max(per_demo) + 1
    shared = _numeric(path, "target", arrays["target"]) if "target" in arrays else None
    if shared is not None:
        per = sorted(f"target_{i}" for i, d in per_demo.items() if "target" in d)
        if per:
            raise DemoFileError(f"{path}: has both 'target' and {per}; give the targets one way")
        if shared.shape == (dim,):
            shared = np.broadcast_to(shared, (n, dim))
        elif shared.shape != (n, dim):
            raise DemoFileError(
                f"{path}: 'target' has shape {shared.shape}, expected ({n}, {dim}) (one row per demo) or ({dim},)"
            )

    demos = []
    for i in range(n):
        d = per_demo.get(i, {})
        for field in ("pose", "time"):
            if field not in d:
                have = f"; it has {sorted(f'{k}_{i}' for k in d)}" if d else ""
                raise DemoFileError(f"{path}: demo {i}: no {field}_{i} array (demos are numbered 0..{n - 1}){have}")
        target = d.get("target", shared[i] if shared is not None else None)
        demos.append(_Demo(
            label=f"demo {i}", time=d["time"], pose=d["pose"], velocity=d.get("velocity"), target=target,
            names={"time": f"time_{i}", "pose": f"pose_{i}", "velocity": f"velocity_{i}",
                   "target": f"target_{i}" if shared is None else f"target[{i}]"},
            where=lambda k: f"sample {k}",
        ))
    return demos


def _read_csv(path: Path, dim: int) -> list[_Demo]:
    try:
        with open(path, newline="") as f:
            lines = [(no, row) for no, row in enumerate(csv.reader(f), start=1)
                     if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")]
    except (UnicodeDecodeError, csv.Error, OSError) as e:
        raise DemoFileError(f"{path}: not a readable CSV file ({_reason(e)})") from None
    if not lines:
        raise DemoFileError(f"{path}: no demos (the file is empty)")
    header_no, header = lines[0]
    header = [c.strip() for c in header]
    axes = axis_names(dim)
    pose_cols, target_cols, vel_cols = list(axes), [f"target_{a}" for a in axes], [f"v{a}" for a in axes]
    known = {"demo", "t", *pose_cols, *target_cols, *vel_cols}
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise DemoFileError(f"{path}: line {header_no}: column(s) {dup} appear more than once")
    unknown = [c for c in header if c not in known]
    if unknown:
        pose_like = [c for c in header if re.fullmatch(r"[xyz]|x[0-9]+", c)]
        hint = f" (pose columns {pose_like}: expected {pose_cols} for dim={dim})" if pose_like != pose_cols else ""
        raise DemoFileError(f"{path}: line {header_no}: unexpected column(s) {unknown}{hint}; "
                            f"expected demo, t, {', '.join(pose_cols)}, {', '.join(target_cols)}"
                            f"[, {', '.join(vel_cols)}]")
    missing = [c for c in ("demo", "t", *pose_cols) if c not in header]
    if missing:
        raise DemoFileError(f"{path}: line {header_no}: missing column(s) {missing} (pose columns for dim={dim}: "
                            f"{pose_cols})")
    if not any(c in header for c in target_cols):
        raise DemoFileError(f"{path}: no target columns {target_cols}: every demo needs the target it was "
                            "recorded against")
    for group in (target_cols, vel_cols):
        have = [c for c in group if c in header]
        if 0 < len(have) < dim:
            lack = [c for c in group if c not in have]
            raise DemoFileError(f"{path}: line {header_no}: columns {have} without {lack}")
    has_vel = vel_cols[0] in header
    cols = {c: header.index(c) for c in header}
    if len(lines) == 1:
        raise DemoFileError(f"{path}: no demos (a header and no rows)")

    ids: list[int] = []
    rows: dict[int, list[tuple[int, list[float]]]] = {}
    order = ["t", *pose_cols, *target_cols, *(vel_cols if has_vel else [])]
    for no, row in lines[1:]:
        if len(row) != len(header):
            raise DemoFileError(f"{path}: line {no}: {len(row)} fields, the header has {len(header)}")
        raw_id = row[cols["demo"]].strip()
        try:
            demo_id = float(raw_id)
            if not demo_id.is_integer():
                raise ValueError
            demo_id = int(demo_id)
        except ValueError:
            raise DemoFileError(f"{path}: line {no}: demo id {raw_id!r} is not an integer") from None
        if not ids or ids[-1] != demo_id:
            if demo_id in rows:
                raise DemoFileError(f"{path}: line {no}: demo {demo_id} continues after other demos' rows "
                                    "(a demo's rows must be contiguous)")
            ids.append(demo_id)
            rows[demo_id] = []
        values = []
        for c in order:
            text = row[cols[c]].strip()
            try:
                values.append(float(text))
            except ValueError:
                raise DemoFileError(f"{path}: line {no}: demo {demo_id}: column {c!r} holds {text!r}, "
                                    "not a number") from None
        rows[demo_id].append((no, values))

    demos = []
    for demo_id in ids:
        line_nos = [no for no, _ in rows[demo_id]]
        a = np.array([v for _, v in rows[demo_id]], np.float64)
        targets = a[:, 1 + dim:1 + 2 * dim]
        finite = np.isfinite(targets).all(axis=1)
        if not finite.all():
            k = int(np.argmin(finite))
            raise DemoFileError(f"{path}: demo {demo_id}: {'/'.join(target_cols)} is NaN or inf at line "
                                f"{line_nos[k]}: {_fmt(targets[k])}")
        changed = np.flatnonzero(np.any(targets != targets[0], axis=1))
        if changed.size:
            k = changed[0]
            raise DemoFileError(f"{path}: demo {demo_id}: target {_fmt(targets[k])} at line {line_nos[k]} differs "
                                f"from its first, {_fmt(targets[0])} (one target per demo)")
        target = targets[0]
        demos.append(_Demo(
            label=f"demo {demo_id}", time=a[:, 0], pose=a[:, 1:1 + dim],
            velocity=a[:, 1 + 2 * dim:] if has_vel else None, target=target,
            names={"time": "t", "pose": "/".join(pose_cols), "velocity": "/".join(vel_cols),
                   "target": "/".join(target_cols)},
            where=lambda k, line_nos=line_nos: f"line {line_nos[k]}",
        ))
    return demos


# -- validation and resampling ------------------------------------------------------------------

def _fmt(a) -> str:
    """A sample or a scalar for a message: [0.1, nan, 0.3] / inf."""
    a = np.asarray(a, np.float64)
    text = ", ".join(f"{x:.6g}" for x in a.reshape(-1))
    return text if a.ndim == 0 else f"[{text}]"


def _validate(path: Path, d: _Demo, dim: int, goal_tolerance: float) -> None:
    name, pre = d.names, f"{path}: {d.label}"
    if d.pose.ndim != 2 or d.pose.shape[1] != dim:
        raise DemoFileError(f"{pre}: {name['pose']} has shape {d.pose.shape}, expected (T, {dim}) positions "
                            f"(dim={dim})")
    if d.time.ndim != 1:
        raise DemoFileError(f"{pre}: {name['time']} has shape {d.time.shape}, expected (T,) time stamps")
    if d.time.shape[0] != d.pose.shape[0]:
        raise DemoFileError(f"{pre}: {name['time']} has {d.time.shape[0]} samples but {name['pose']} has "
                            f"{d.pose.shape[0]}")
    if d.velocity is not None:
        v = d.velocity
        if v.ndim != 2 or v.shape[1] != dim:
            raise DemoFileError(f"{pre}: {name['velocity']} has shape {v.shape}, expected (T, {dim}) velocities "
                                f"(dim={dim})")
        if v.shape[0] != d.pose.shape[0]:
            raise DemoFileError(f"{pre}: {name['velocity']} has {v.shape[0]} samples but {name['pose']} has "
                                f"{d.pose.shape[0]}")
    if d.target is None:
        raise DemoFileError(f"{pre}: no target (give {name['target']}, or one 'target' array (n, {dim}))")
    if d.target.shape != (dim,):
        raise DemoFileError(f"{pre}: {name['target']} has shape {d.target.shape}, expected ({dim},)")
    for field, a in (("time", d.time), ("pose", d.pose), ("velocity", d.velocity)):
        if a is None:
            continue
        bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise DemoFileError(f"{pre}: {name[field]} is NaN or inf at {d.where(k)}: {_fmt(a[k])}")
    if not np.isfinite(d.target).all():
        raise DemoFileError(f"{pre}: {name['target']} is NaN or inf: {_fmt(d.target)}")
    if d.time.shape[0] < 2:
        raise DemoFileError(f"{pre}: {d.time.shape[0]} sample(s), need at least 2")
    step = np.diff(d.time)
    if np.any(step <= 0):
        k = int(np.argmax(step <= 0)) + 1
        raise DemoFileError(f"{pre}: {name['time']} is not strictly increasing at {d.where(k)}: "
                            f"{float(d.time[k])!r} s after {float(d.time[k - 1])!r} s")
    gap = float(np.linalg.norm(d.pose[-1] - d.target))
    if not gap <= goal_tolerance:
        raise DemoFileError(f"{pre}: ends {gap:.4g} m from its target, more than goal_tolerance={goal_tolerance:g} "
                            f"(last pose {_fmt(d.pose[-1])}, target {_fmt(d.target)}; world frame, metres?)")


def _resample(path: Path, d: _Demo, ctrl_dt: float, min_points: int, smooth_window, smooth_order
              ) -> tuple[np.ndarray, np.ndarray]:
    """(pose (L, dim), velocity (L, dim)) float32 on the control grid."""
    pre = f"{path}: {d.label}"
    rel = d.time - d.time[0]
    steps = rel / ctrl_dt
    if np.all(np.abs(steps - np.arange(len(steps))) <= _GRID_TOL):
        pose, vel = d.pose, d.velocity
    else:
        n = int(math.ceil(steps[-1] - _GRID_TOL)) + 1
        grid = ctrl_dt * np.arange(n, dtype=np.float64)
        interp = lambda a: np.stack([np.interp(grid, rel, a[:, j]) for j in range(a.shape[1])], axis=1)  # noqa: E731
        pose = interp(d.pose)
        vel = None if d.velocity is None else interp(d.velocity)
    if pose.shape[0] < min_points:
        raise DemoFileError(f"{pre}: {rel[-1]:.4g} s long, {pose.shape[0]} control steps of ctrl_dt={ctrl_dt:.4g} s "
                            f"({d.time.shape[0]} samples in the file); need at least min_points={min_points}")
    if smooth_window is not None:
        try:
            pose = trajectories.savgol_smooth(pose, smooth_window, smooth_order)
            vel = None if vel is None else trajectories.savgol_smooth(vel, smooth_window, smooth_order)
        except ValueError as e:
            raise DemoFileError(f"{pre}: {e}") from None
    pose = pose.astype(np.float32)
    if vel is None:
        # Forward differences over one control step, zero at the last pose: the expert demos' convention.
        vel = np.zeros_like(pose)
        vel[:-1] = np.diff(pose, axis=0) / ctrl_dt
    return pose, np.asarray(vel, np.float32)


def _pad(poses, velocities, target) -> dict[str, np.ndarray]:
    horizon = max(p.shape[0] for p in poses)
    dim = poses[0].shape[1]
    pose = np.empty((len(poses), horizon, dim), np.float32)
    velocity = np.zeros((len(poses), horizon, dim), np.float32)
    for i, (p, v) in enumerate(zip(poses, velocities)):
        pose[i, :len(p)], pose[i, len(p):] = p, p[-1]
        velocity[i, :len(v)] = v
    return {"pose": pose, "velocity": velocity, "length": np.array([len(p) for p in poses], np.int64),
            "target": np.asarray(target, np.float32)}
