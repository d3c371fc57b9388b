"""The deployable policy (refine/policy.py), its loader (experiment/deploy.py) and play, on one
tiny real run of SAC-GMM on the lever (train.py's config layers, depth image, time-aware and
standardised state, the stable + attractor action space).

The run's program is built on a `Recorder` of the lever env, which reports through host
callbacks every velocity commanded to `env.step` and every sensor image SAC is shown, without
changing the env's state, so the run's checkpoints are those of the plain env and the trainer's
own compiled `evaluate` is the reference the policy is checked against.
"""
import contextlib
import json
import math
import pickle
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from PIL import Image

from envs.base import MjxEnv
from sacgmm_jax.experiment import config as config_lib, deploy, play, run as run_lib
from sacgmm_jax.refine import demo_file, policy as policy_lib, trainer

# tests/test_trainer.py's tiny sizes, through the lever's and sacgmm's config layers
TINY = {"env": "lever", "agent": "sacgmm", "num_envs": 2, "interactions": 8, "window": 4, "updates_per_iteration": 1,
        "warmup": 0, "buffer_capacity": 256, "chunk_iterations": 1, "eval_every": 4, "eval_episodes": 2,
        "final_eval_episodes": 2, "checkpoint_every": 4, "episode_steps": 12, "image_size": 16,
        "sac.batch_size": 8, "sac.latent_dim": 4, "sac.hidden": (16, 16), "sac.encoder_features": (4, 4, 4),
        "sac.critic_layer_norm": False, "skill.max_iter": 30}


def lever_demos(n: int = 3, steps: int = 60) -> dict:
    """Straight-segment demos of the lever task (start, above the handle, the handle, 6 cm along
    the slide): what a file of a researcher's demos holds, without running the expert."""
    rng = np.random.default_rng(0)
    targets = np.stack([rng.uniform(-0.05, 0.05, n), rng.uniform(0.1, 0.2, n), rng.uniform(0.05, 0.09, n)], 1)
    poses = []
    for t in targets:
        corners = np.stack([t + [0.03, -0.23, 0.065], t + [0.0, 0.0, 0.06], t, t + [0.06, 0.0, 0.0]])
        s = np.linspace(0, 3, steps)
        poses.append(np.stack([np.interp(s, np.arange(4), corners[:, k]) for k in range(3)], 1))
    pose = np.stack(poses).astype(np.float32)
    velocity = np.zeros_like(pose)
    velocity[:, :-1] = np.diff(pose, axis=1) * 30.0
    return {"pose": pose, "velocity": velocity, "length": np.full(n, steps), "target": targets.astype(np.float32)}


class Recorder:
    """The env, reporting (while `on`) the velocity each live `step` applies and each image SAC
    is shown, keyed by the episode's observed target and the step count."""

    def __init__(self, env):
        self.env, self.on, self.velocities, self.images = env, False, {}, {}

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _key(self, target, step):
        return tuple(np.asarray(target).round(7).tolist()), int(step)

    def _velocity(self, target, step, done, pose, v):
        if self.on and not done:
            key = self._key(target, step)
            assert key not in self.velocities, key
            self.velocities[key] = (np.asarray(pose), np.asarray(v))

    def _image(self, target, step, done, image):
        if self.on and not done:
            self.images[self._key(target, step)] = np.asarray(image)

    def step(self, state, action):
        ms = self.env.config.max_speed
        jax.debug.callback(self._velocity, state.obs["target"], state.info["step"], state.done, state.obs["pose"],
                           jnp.clip(jnp.nan_to_num(action), -ms, ms))
        return self.env.step(state, action)

    def sensor_image(self, state):
        image = self.env.sensor_image(state)
        jax.debug.callback(self._image, state.obs["target"], state.info["step"], state.done, image)
        return image

    @contextlib.contextmanager
    def recording(self):
        self.velocities, self.images, self.on = {}, {}, True
        try:
            yield self
        finally:
            jax.effects_barrier()
            self.on = False


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("policy")
    demo_file.save_demo_file(d / "demos.npz", lever_demos(), ctrl_dt=1 / 30)
    cfg = config_lib.resolve({**TINY, "demos": str(d / "demos.npz"), "cache_dir": str(d / "cache")})
    assert cfg.time_aware and cfg.sac.normalize_state and cfg.delta.stable and cfg.delta.adapt_attractor
    plain = run_lib.prepare(cfg)
    recorder = Recorder(plain.env)
    program = trainer.build(cfg, recorder, plain.skill)
    summary = run_lib.run(cfg, d / "run", progress=False, program=program)
    return SimpleNamespace(dir=d / "run", cfg=cfg, program=program, recorder=recorder, summary=summary)


@pytest.fixture(scope="module")
def loaded(tiny_run):
    return deploy.load(tiny_run.dir)


def _episodes(rec: Recorder, window: int):
    """Per episode (by observed target): target (3,), poses (L, 3), velocities (L, 3) and the
    images shown (L, C, H, W; zeros between decisions) of its L live steps."""
    out = []
    for target in sorted({k[0] for k in rec.velocities}):
        steps = sorted(s for t, s in rec.velocities if t == target)
        assert steps == list(range(len(steps)))
        decided = sorted(s for t, s in rec.images if t == target)
        assert decided == [s for s in steps if s % window == 0]   # SAC saw an image at every decision
        shape = rec.images[(target, 0)].shape
        images = np.stack([rec.images.get((target, s), np.zeros(shape, np.float32)) for s in steps])
        poses, vels = (np.stack([rec.velocities[(target, s)][i] for s in steps]) for i in (0, 1))
        out.append((np.asarray(target, np.float32), poses, vels, images))
    return out


def test_policy_commands_the_velocities_of_the_trainers_evaluation(tiny_run, loaded, request):
    cfg, policy = tiny_run.cfg, loaded.policy
    # On a GPU the networks' matmuls run in TF32 and the batched evaluation sums them in another
    # order than one policy step (H100, 2026-12-23: 2.5e-5 m/s apart); on the CPU 1e-5 holds, but
    # for the Warp physics, whose evaluation program XLA compiles around Warp's kernels (CPU,
    # 2026-12-24: 1.2e-5 m/s apart).
    warp = request.config.getoption("--physics") == "warp"   # tests/conftest.py
    atol = 1e-5 if jax.default_backend() == "cpu" and not warp else 5e-5
    keys = run_lib.episode_keys(jax.random.key(11), 0, cfg.eval_episodes)   # the compiled batch size
    step, base_step = jax.jit(policy_lib.step), jax.jit(policy_lib.base_step)

    def scan_policy(target, poses, images):
        def body(ws, x):
            v, ws = policy_lib.step(policy, ws, x[0], target, x[1])
            return ws, v
        return jax.lax.scan(body, policy_lib.initial_state(policy), (poses, images))[1]

    batched = jax.jit(jax.vmap(scan_policy))
    for base in (False, True):
        with tiny_run.recorder.recording() as rec:
            jax.block_until_ready(tiny_run.program.evaluate(loaded.agent, keys, base))
        episodes = _episodes(rec, cfg.window)
        assert len(episodes) == cfg.eval_episodes
        adapted = 0.0
        for target, poses, vels, images in episodes:
            assert len(vels) == cfg.episode_steps   # no episode ends early: the whole clock is compared
            ws, out = policy_lib.initial_state(policy), []
            for pose, image in zip(poses, images):
                v, ws = (base_step if base else step)(policy, ws, pose, target, image)
                out.append(np.asarray(v))
            np.testing.assert_allclose(np.stack(out), vels, atol=atol, rtol=0)
            adapted = max(adapted, float(np.max(np.abs(np.stack(
                [np.asarray(base_step(policy, ws, p, target)[0]) for p in poses]) - vels))))
            assert int(ws.step) == len(poses) and int(ws.counter) == len(poses) % cfg.window
        if not base:   # the adapted mixture commands other velocities than the base one
            assert adapted > 1e-4
            targets, poses, vels, images = (np.stack(x) for x in zip(*episodes))
            np.testing.assert_allclose(batched(targets, poses, images), vels, atol=atol, rtol=0)


def test_loader_restores_the_agent_and_holds_no_env(tiny_run, loaded):
    cfg, policy = tiny_run.cfg, loaded.policy
    assert loaded.step == cfg.interactions and loaded.cfg == cfg
    assert (policy.agent, policy.window, policy.time_aware, policy.episode_steps) == ("sacgmm", 4, True, 12)
    assert policy.image_shape == (1, 16, 16) and policy.action_dim == tiny_run.program.spec.action_dim
    assert policy.max_speed == tiny_run.program.env.config.max_speed and policy.delta == cfg.delta
    # the running state statistics came from the checkpoint (the template's are zeros): one state
    # per env per iteration
    assert float(loaded.agent.state_stats[0]) == cfg.interactions
    np.testing.assert_allclose(policy.state_scale[0], loaded.agent.state_stats[1])
    older = deploy.load(tiny_run.dir, which=4)
    assert older.step == 4 and float(older.agent.state_stats[0]) == 4
    assert any(not np.allclose(a, b)
               for a, b in zip(jax.tree.leaves(older.policy.actor), jax.tree.leaves(policy.actor)))
    # env-free: array leaves and plain static fields only, and it pickles
    assert all(isinstance(x, jax.Array) for x in jax.tree.leaves(policy))
    assert not any(isinstance(getattr(policy, f), MjxEnv) for f in policy.__dataclass_fields__)
    again = pickle.loads(pickle.dumps(policy))
    ws = policy_lib.initial_state(again)
    image = jnp.zeros(policy.image_shape)
    np.testing.assert_array_equal(policy_lib.step(again, ws, jnp.ones(3), jnp.zeros(3), image)[0],
                                  policy_lib.step(policy, ws, jnp.ones(3), jnp.zeros(3), image)[0])
    # several robots at once: one window state per robot, the policy shared
    many = policy_lib.initial_state(policy, (2,))
    v, many = jax.vmap(policy_lib.step, in_axes=(None, 0, 0, 0, 0))(
        policy, many, jnp.ones((2, 3)), jnp.zeros((2, 3)), jnp.zeros((2,) + policy.image_shape))
    assert v.shape == (2, 3) and many.counter.tolist() == [1, 1] and many.cond.in_mean.shape[0] == 2
    with pytest.raises(ValueError, match="needs its SAC agent's state"):
        policy_lib.make(policy.skill, None, agent="sacgmm", window=4, max_speed=0.15, time_aware=True,
                        episode_steps=12)
    with pytest.raises(ValueError, match="image must have shape"):
        policy_lib.step(policy, ws, jnp.ones(3), jnp.zeros(3), jnp.zeros((1, 8, 8)))


def test_selected_is_the_best_evaluated_policy_of_the_summary(tiny_run):
    """deploy.load(..., "selected") gives the policy summary.json's "selected" scored: its
    decision, and the same outcomes on the final episodes."""
    cfg, sel = tiny_run.cfg, tiny_run.summary["selected"]
    loaded = deploy.load(tiny_run.dir, "selected")
    assert loaded.step == sel["decisions"]
    k_final = jax.random.split(jax.random.key(cfg.seed), 4)[3]
    again = run_lib._evaluate(loaded.program, loaded.agent, k_final, cfg.final_eval_episodes)
    logged = [r for r in map(json.loads, (tiny_run.dir / "metrics.jsonl").read_text().splitlines())
              if r["kind"] == "selected"][0]
    assert again["outcomes"] == logged["outcomes"] and again["success"] == sel["success"]


def test_loader_errors_are_one_line(tiny_run, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    (tmp_path / "empty").mkdir()
    (tmp_path / "fresh").mkdir()
    (tmp_path / "fresh" / "config.yaml").write_text((tiny_run.dir / "config.yaml").read_text())
    (tmp_path / "old").mkdir()
    saved = yaml.safe_load((tiny_run.dir / "config.yaml").read_text())
    (tmp_path / "old" / "config.yaml").write_text(yaml.safe_dump({**saved, "bogus_key": 1}))
    cases = [(tmp_path / "missing", "latest", "no such run directory"),
             (tmp_path / "file", "latest", "is not a directory"),
             (tmp_path / "empty", "latest", "holds no run: it has no config.yaml"),
             (tmp_path / "fresh", "latest", "holds a run without a checkpoint"),
             (tmp_path / "old", "latest", "does not load as a config of this code"),
             (tiny_run.dir, 5, r"which must be 'latest', 'selected' or one of the checkpoints .*\[4, 8\]"),
             (tiny_run.dir, "newest", "which must be 'latest'")]
    for path, which, message in cases:
        with pytest.raises(ValueError, match=message) as e:
            deploy.load_policy(path, which)
        assert "\n" not in str(e.value)
    assert not (tmp_path / "fresh" / "checkpoints").exists()   # a failed load creates nothing
    with pytest.raises(SystemExit) as e:
        play.main([str(tmp_path / "empty")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "holds no run" in err and "\n" not in err


def test_play_writes_the_two_side_by_side(tiny_run, tmp_path, capsys):
    out = tmp_path / "watch" / "play.gif"
    size, every, episodes = 24, 4, 2
    assert play.main([str(tiny_run.dir), "--episodes", str(episodes), "--out", str(out), "--size", str(size),
                      "--every", str(every)]) == 0
    printed = capsys.readouterr().out
    per_episode = math.ceil(tiny_run.cfg.episode_steps / every) + 1
    with Image.open(out) as gif:
        assert gif.n_frames == episodes * per_episode
        assert gif.size[0] == 2 * 2 * size + 4 and gif.size[1] > 2 * size   # two panels at --scale 2, text above
    lines = dict(line.split(": ", 1) for line in printed.splitlines() if line.startswith(("refined", "base GMM")))
    assert len(lines["refined"].split()) == len(lines["base GMM"].split()) == episodes
    # the default keys are the final evaluation's: the same outcomes as the run logged
    final = [r for r in map(json.loads, (tiny_run.dir / "metrics.jsonl").read_text().splitlines())
             if r["kind"] == "final"][0]
    assert lines["refined"].split() == ["success" if x else "fail" for x in final["outcomes"][:episodes]]
    assert f"wrote {out}" in printed
