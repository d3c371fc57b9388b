"""Watch a trained run: its refined policy and the base GMM side by side, as a GIF (and MP4).

    python -m sacgmm_jax.experiment.play runs/lever --episodes 3

Loads the run (`deploy.load`), runs `--episodes` deterministic episodes of the deployable
policy (`refine.policy.step` driving `env.step`) and of the base GMM (`policy.base_step`) on
the same keys, so each pair shares the object's placement and the target's observation noise,
and writes RUN_DIR/play.gif (or --out) with the two side by side and each episode's outcome on
its frames. The keys are by default the run's final evaluation's (episode i on fold_in(k_final,
i), as `run.py` draws them), so the outcomes can be checked against metrics.jsonl's "final" (with
`--which selected`, "selected") and
"baseline" records, which are printed beside them; `--seed S` draws others.

Frames come from the env's own ray-cast camera (`envs.camera.rgb_image`, as the lever's and
door's sensors render) placed at a scene viewpoint, inside the compiled episode: no OpenGL, so
this runs on a headless CPU. A frame every `--every` control steps at `--size` pixels, enlarged
`--scale` times; the MP4 needs an ffmpeg (`envs.render.ffmpeg_binary`) and is skipped without.
"""
from __future__ import annotations

import functools
import json
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import camera as camera_lib
from envs import render
from envs.base import select
from sacgmm_jax.experiment import cli, deploy, run as run_lib
from sacgmm_jax.refine import policy as policy_lib

# Scene viewpoints, as MuJoCo's free camera: lookat (3,), distance (m), azimuth, elevation (deg).
VIEWS = {
    "lever": ((0.0, 0.03, 0.05), 0.55, 60.0, -40.0),
    "door": ((0.0, 0.05, 0.08), 0.6, 60.0, -35.0),
    "peg": ((0.0, 0.0, 0.1), 0.55, 60.0, -30.0),
}
DEFAULT_VIEW = ((0.0, 0.1, 0.08), 0.75, 60.0, -30.0)   # envs/render.py's framing
FOVY = 45.0
GREEN, RED, WHITE = (60, 200, 90), (230, 70, 60), (235, 235, 235)


def view_pose(lookat, distance: float, azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera position (3,) and orientation (3, 3) (columns: the camera's x right, y up, z back
    in the world frame, as mjx.Data.cam_xmat) of a free camera looking at `lookat`."""
    az, el = np.deg2rad(azimuth), np.deg2rad(elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    pos = np.asarray(lookat, float) - distance * forward
    return pos.astype(np.float32), np.stack([right, up, -forward], axis=1).astype(np.float32)


def scene_camera(env, size: int, fovy: float = FOVY) -> camera_lib.PinholeCamera:
    """A size x size ray-cast camera seeing every geom group. It borrows the model's first
    `<camera>` slot; `render_frame` moves that slot to the viewpoint in a copy of the data."""
    name = env.mj_model.camera(0).name
    return camera_lib.make_camera(env.mj_model, name, size, size, near=0.0, far=5.0, fovy=fovy)


def render_frame(env, cam: camera_lib.PinholeCamera, pos: jax.Array, xmat: jax.Array, state) -> jax.Array:
    """(H, W, 3) uint8 RGB picture of one env state from the viewpoint (pos (3,), xmat (3, 3))."""
    data = state.data.replace(cam_xpos=state.data.cam_xpos.at[cam.cam_id].set(pos),
                              cam_xmat=state.data.cam_xmat.at[cam.cam_id].set(xmat))
    placed = getattr(env, "placed_model", None)
    model = placed(state.info["object_pos"]) if placed is not None and "object_pos" in state.info else env.mjx_model
    rgb = camera_lib.rgb_image(cam, model, data)
    return jnp.round(255.0 * jnp.moveaxis(rgb, 0, -1)).astype(jnp.uint8)


def episode(env, cam, pos, xmat, every: int, policy: policy_lib.Policy, key: jax.Array, base: jax.Array) -> dict:
    """One deterministic episode of one robot on `key`: the policy (base False) or the base GMM
    (base True, a traced flag: both share one compile). Unbatched, so the SAC decision and the
    sensor image run only on the steps that decide. Returns frames (F, H, W, 3) uint8 with F =
    ceil(T / every) + 1 (before steps 0, every, ... and after the last; T = episode_steps), and
    success (), return () and steps () as the trainer's evaluation counts them."""
    T = env.config.episode_steps
    s0 = env.reset(key)

    def control(carry, _):
        s, ws, done, success, ret, steps = carry
        pose, target = s.obs["pose"], s.obs["target"]

        def refined():
            image = None
            if policy.image_shape is not None:
                image = jax.lax.cond(ws.counter == 0, lambda: env.sensor_image(s),
                                     lambda: jnp.zeros(policy.image_shape, jnp.float32))
            return policy_lib.step(policy, ws, pose, target, image)

        v, ws2 = jax.lax.cond(base, lambda: policy_lib.base_step(policy, ws, pose, target), refined)
        s2 = env.step(s, v)
        live = ~done
        success = success | (live & (s2.metrics["success"] > 0.5))
        ret = ret + jnp.where(live, s2.reward, 0.0)
        steps = steps + live.astype(jnp.int32)
        return (select(done, s, s2), ws2, done | s2.done, success, ret, steps), None

    def block(carry, _):
        frame = render_frame(env, cam, pos, xmat, carry[0])
        carry, _ = jax.lax.scan(control, carry, None, length=every)
        return carry, frame

    init = (s0, policy_lib.initial_state(policy), jnp.zeros((), bool), jnp.zeros((), bool), jnp.zeros(()),
            jnp.zeros((), jnp.int32))
    carry, frames = jax.lax.scan(block, init, None, length=math.ceil(T / every))
    frames = jnp.concatenate([frames, render_frame(env, cam, pos, xmat, carry[0])[None]])
    return {"frames": frames, "success": carry[3], "return": carry[4], "steps": carry[5]}


def _label(frame: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]], scale: int) -> np.ndarray:
    """The frame enlarged `scale` times under a strip with `lines` of (text, colour)."""
    from PIL import Image, ImageDraw

    big = np.repeat(np.repeat(frame, scale, axis=0), scale, axis=1)
    strip = 12 * len(lines) + 4
    canvas = Image.new("RGB", (big.shape[1], big.shape[0] + strip), (20, 20, 24))
    canvas.paste(Image.fromarray(big), (0, strip))
    draw = ImageDraw.Draw(canvas)
    for i, (text, colour) in enumerate(lines):
        draw.text((3, 2 + 12 * i), text, fill=colour)
    return np.asarray(canvas)


def compose(refined: dict, base: dict, i: int, episodes: int, every: int, steps: int, agent: str,
            scale: int) -> list[np.ndarray]:
    """Side-by-side frames (H', 2 W', 3) uint8 of one episode pair, outcomes and time written on."""
    out = []
    for f, (a, b) in enumerate(zip(refined["frames"], base["frames"])):
        t = min(f * every, steps)
        panels = []
        for name, rec, frame in ((f"refined ({agent})", refined, a), ("base GMM", base, b)):
            ok = bool(rec["success"])
            panels.append(_label(np.asarray(frame), [
                (name, WHITE),
                (f"ep {i + 1}/{episodes}: " + (f"success at step {int(rec['steps'])}" if ok else "fail"),
                 GREEN if ok else RED),
                (f"t = {t}/{steps}", WHITE)], scale))
        gap = np.full((panels[0].shape[0], 4, 3), 20, np.uint8)
        out.append(np.concatenate([panels[0], gap, panels[1]], axis=1))
    return out


def _recorded(run_dir: Path, n: int, kind: str = "final") -> dict[str, list[int]]:
    """The first n per-episode outcomes of the run's `kind` ("final": the last policy's;
    "selected": the best-evaluated one's) and base-GMM evaluations, if logged, as
    {"final", "baseline"}."""
    path = run_dir / "metrics.jsonl"
    out = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            r = json.loads(line)
            if r.get("kind") in (kind, "baseline") and "outcomes" in r:
                out["baseline" if r["kind"] == "baseline" else "final"] = r["outcomes"][:n]
    return out


def play(run_dir: str | Path, episodes: int = 3, which: str | int = "latest", out: str | Path | None = None,
         size: int = 96, every: int = 2, scale: int = 2, seed: int | None = None, mp4: bool = True,
         fps: float | None = None, report=print) -> dict:
    """Run the episodes and write the video(s); returns {"gif", "mp4" (or None), "refined" and
    "base" (per-episode successes), "frames" (in the GIF), "recorded" (the run's logged outcomes)}."""
    for name, v, lo in (("episodes", episodes, 1), ("size", size, 8), ("every", every, 1), ("scale", scale, 1)):
        if int(v) != v or v < lo:
            raise ValueError(f"--{name} must be an integer >= {lo}, got {v}")
    loaded = deploy.load(run_dir, which)
    cfg, env, policy = loaded.cfg, loaded.program.env, loaded.policy
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "play.gif"
    if out.suffix.lower() != ".gif":
        raise ValueError(f"--out must name a .gif file, got {str(out)!r}")
    if seed is None:   # the run's final evaluation's episodes (run.py: k_init, k_demo, k_eval, k_final)
        key = jax.random.split(jax.random.key(cfg.seed), 4)[3]
    else:
        key = jax.random.key(seed)
    keys = run_lib.episode_keys(key, 0, episodes)
    cam = scene_camera(env, size)
    pos, xmat = view_pose(*VIEWS.get(cfg.env, DEFAULT_VIEW))
    run_episode = jax.jit(functools.partial(episode, env, cam, jnp.asarray(pos), jnp.asarray(xmat), every))
    report(f"{cfg.agent} on {cfg.env}, checkpoint {loaded.step}: {episodes} episode(s) of the refined policy and "
           f"the base GMM (the first compiles the episode, about a minute on a CPU) ...")
    frames, refined_ok, base_ok = [], [], []
    T = env.config.episode_steps
    for i in range(episodes):
        rec = {name: jax.device_get(run_episode(policy, keys[i], jnp.asarray(is_base)))
               for name, is_base in (("refined", False), ("base", True))}
        refined_ok.append(bool(rec["refined"]["success"]))
        base_ok.append(bool(rec["base"]["success"]))
        frames += compose(rec["refined"], rec["base"], i, episodes, every, T, cfg.agent, scale)
    fps = fps or 1.0 / (env.config.ctrl_dt * every)   # real time
    gif = render.save_gif(np.stack(frames), out, fps=fps)
    video = None
    if mp4:
        try:
            video = render.save_mp4(np.stack(frames), out.with_suffix(".mp4"), fps=fps)
        except (RuntimeError, OSError) as e:   # no ffmpeg, or it failed: the GIF is there
            report(f"no MP4: {' '.join(str(e).split())}")
    # the policy the final evaluation ran: the last one, or the best-evaluated one ("selected")
    final = which == "selected" or loaded.step is None or loaded.step >= cfg.interactions
    recorded = _recorded(run_dir, episodes, "selected" if which == "selected" else "final") \
        if seed is None and final else {}
    return {"gif": gif, "mp4": video, "refined": refined_ok, "base": base_ok, "frames": len(frames),
            "recorded": recorded}


def _outcomes(xs) -> str:
    return " ".join("success" if x else "fail" for x in xs)


def main(argv: list[str] | None = None) -> int:
    p = cli.Parser(prog="python -m sacgmm_jax.experiment.play", description=__doc__)
    p.add_argument("run_dir", metavar="RUN_DIR", help="a train.py run's output directory")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--which", default="latest", help="'latest', 'selected' (the best-evaluated policy) or the decision count of a checkpoint")
    p.add_argument("--out", help="the GIF to write (default RUN_DIR/play.gif); the MP4 goes beside it")
    p.add_argument("--size", type=int, default=96, help="frame height and width (pixels) before --scale")
    p.add_argument("--every", type=int, default=2, help="a frame every this many control steps")
    p.add_argument("--scale", type=int, default=2, help="enlarge each frame this many times")
    p.add_argument("--seed", type=int, help="draw the episodes from this key (default: the final evaluation's)")
    p.add_argument("--fps", type=float, help="frames per second (default: real time)")
    p.add_argument("--no-mp4", dest="mp4", action="store_false", help="write the GIF only")

    def body() -> int:
        a = p.parse_args(sys.argv[1:] if argv is None else argv)
        res = play(a.run_dir, a.episodes, a.which, a.out, a.size, a.every, a.scale, a.seed, a.mp4, a.fps,
                   report=lambda m: print(m, file=sys.stderr, flush=True))
        print(f"refined: {_outcomes(res['refined'])}")
        print(f"base GMM: {_outcomes(res['base'])}")
        rec = res["recorded"]
        if rec:
            print("the run's final evaluation, same episodes: refined "
                  f"{_outcomes(rec.get('final', []))}; base GMM {_outcomes(rec.get('baseline', []))}")
        print(f"wrote {res['gif']}" + (f" and {res['mp4']}" if res["mp4"] else "") + f" ({res['frames']} frames)")
        return 0

    return cli.main_of(body)


if __name__ == "__main__":
    sys.exit(main())
