"""The SAC-GMM training program at tiny sizes: every agent on every env, determinism, resume."""
import json

import jax
import numpy as np
import pytest

import envs
from point_env import linear_skill
from sacgmm_jax.experiment import run as run_lib
from sacgmm_jax.rl import sac
from sacgmm_jax.refine import trainer

TINY_SAC = sac.SacConfig(batch_size=8, latent_dim=4, hidden=(16, 16), encoder_features=(4, 4, 4), init_alpha=1.0,
                         ae_lr=3e-5, critic_layer_norm=False, normalize_state=False)


def tiny_cfg(env, agent, **kw):
    base = dict(env=env, agent=agent, num_envs=2, interactions=8, window=4, updates_per_iteration=1,
                warmup=0, buffer_capacity=256, chunk_iterations=1, eval_every=4, eval_episodes=2,
                final_eval_episodes=2, checkpoint_every=2, episode_steps=12, image_size=16,
                demo_episodes=2, sac=TINY_SAC, time_aware=False, cache_dir="")
    base.update(kw)
    return trainer.TrainConfig(**base)


@pytest.fixture(scope="module")
def skill():
    return linear_skill()


@pytest.fixture(scope="module")
def lever_program(skill):
    cfg = tiny_cfg("lever", "sacgmm", interactions=8)
    return trainer.build(cfg, envs.make("lever", **cfg.env_overrides()), skill)


# SAC-GMM with its sensor on every env; the per-step baselines sensor-free, so each case costs
# one compile of the env step with (or without) the image encoder, not both.
@pytest.mark.parametrize("env_name", ["peg", "lever", "door"])
@pytest.mark.parametrize("agent", ["sacgmm", "resgmm", "sac"])
def test_one_training_chunk_runs(env_name, agent, skill, request):
    cfg = tiny_cfg(env_name, agent, sensor=agent == "sacgmm")
    if (env_name, agent) == ("lever", "sacgmm"):  # the same config as lever_program: share its compiles
        program = request.getfixturevalue("lever_program")
        assert program.cfg == cfg
    else:
        program = trainer.build(cfg, envs.make(env_name, **cfg.env_overrides()), skill)
    ts = program.init(jax.random.key(0))
    if program.add_demos is not None:
        ts = program.add_demos(ts, jax.random.key(1))
        assert int(ts.buffer.size) > 0
    ts, metrics = program.chunk(ts, True)
    metrics = jax.device_get(metrics)
    assert int(ts.decisions) == cfg.num_envs
    steps = int(ts.env_steps)
    assert 0 < steps <= cfg.num_envs * program.spec.window
    for name in ("critic_loss", "actor_loss") + (("recon_loss",) if cfg.sensor else ()):
        assert np.isfinite(metrics[name]), name


def test_gmm_agent_only_evaluates(skill, tmp_path):
    cfg = tiny_cfg("lever", "gmm")
    summary = run_lib.run(cfg, tmp_path, progress=False,
                          program=trainer.build(cfg, envs.make("lever", **cfg.env_overrides()), skill))
    assert summary["interactions"] == 0 and summary["final"]["trials"] == cfg.final_eval_episodes
    # the base GMM runs the final evaluation's episodes: for the GMM agent the two are one
    assert summary["final"] == summary["base_gmm"]
    assert summary["paired"] == {"diff": 0.0, "ci95": [0.0, 0.0], "agent_only": 0, "base_only": 0,
                                 "episodes": cfg.final_eval_episodes}


def test_paired_difference_against_its_closed_form():
    agent = np.array([1, 1, 0, 1, 0, 1, 1, 0, 1, 1])
    base = np.array([0, 1, 0, 0, 0, 1, 0, 1, 1, 0])
    p = run_lib.paired_difference(agent, base)
    d = agent - base                       # +1 x4, -1 x1, 0 x5
    half = 1.96 * np.std(d, ddof=1) / np.sqrt(10)
    assert p["diff"] == pytest.approx(0.3) and p["ci95"] == pytest.approx([0.3 - half, 0.3 + half])
    assert (p["agent_only"], p["base_only"], p["episodes"]) == (4, 1, 10)
    with pytest.raises(ValueError, match="equal-length"):
        run_lib.paired_difference(agent, base[:5])


def test_every_agents_baseline_is_the_gmm(skill):
    """The base-GMM evaluation runs the skill for every agent: a `sac` run's baseline is the GMM
    (not zero velocity), with the same episodes as the `gmm` agent's on the same keys."""
    from point_env import PointEnv

    keys = run_lib.episode_keys(jax.random.key(3), 0, 6)
    out = {}
    for agent in ("gmm", "sac", "resgmm", "sacgmm"):
        cfg = tiny_cfg("point", agent, sensor=False, episode_steps=40, window=4, noise=0.01)
        program = trainer.build(cfg, PointEnv(**cfg.env_overrides()), skill)
        out[agent] = jax.device_get(program.evaluate(program.init(jax.random.key(0)).agent, keys, True))
    assert 0 < out["gmm"]["success"].sum() < len(keys)  # some episodes succeed, some fail
    for agent in ("sac", "resgmm", "sacgmm"):
        for name in ("success", "return"):
            np.testing.assert_allclose(out[agent][name], out["gmm"][name], atol=1e-6, err_msg=f"{agent} {name}")


def test_evaluation_episodes_do_not_depend_on_the_batch(skill):
    """Each episode follows its own key: 4 episodes in one call of 4 are the same as in two
    calls of 2 (the final evaluation's batch size, final_eval_batch, is a speed knob only)."""
    from point_env import PointEnv

    cfg = tiny_cfg("point", "sacgmm", sensor=False, episode_steps=8, window=4, noise=0.05)
    program = trainer.build(cfg, PointEnv(**cfg.env_overrides()), skill)
    agent = program.init(jax.random.key(0)).agent
    keys = run_lib.episode_keys(jax.random.key(5), 0, 4)
    whole = jax.device_get(program.evaluate(agent, keys, False))
    parts = [jax.device_get(program.evaluate(agent, keys[i:i + 2], False)) for i in (0, 2)]
    for name in ("success", "return"):
        np.testing.assert_allclose(whole[name], np.concatenate([p[name] for p in parts]), atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(jax.random.key_data(run_lib.episode_keys(jax.random.key(5), 2, 2)),
                                  jax.random.key_data(keys[2:]))
    assert run_lib._evaluate(program, agent, jax.random.key(5), 4, batch=4) == \
        run_lib._evaluate(program, agent, jax.random.key(5), 4, batch=2)
    # 3 episodes in calls of 2: the last call is padded (no new shape) and cut back to 3.
    three = run_lib._evaluate(program, agent, jax.random.key(5), 3, batch=2)
    assert three["trials"] == 3 and three["successes"] == int(whole["success"][:3].sum())
    assert program.cfg.eval_batch == program.cfg.eval_episodes  # 0 = eval_episodes
    assert tiny_cfg("point", "sacgmm", eval_episodes=2, final_eval_episodes=8, final_eval_batch=8).eval_batch == 8
    with pytest.raises(ValueError, match="final_eval_batch must be >= 0"):
        tiny_cfg("lever", "sacgmm", final_eval_batch=-1)


def test_the_best_evaluated_policy_is_kept_and_scored_on_the_final_episodes(skill):
    """keep_best keeps the policy of the highest periodic evaluation (the later of equal ones),
    best_agent puts it in place, and the final record is the last policy's own where the two are
    one: scripted evaluations 0.5, 0.2, 0.5, 0.1 on four different agents keep the third."""
    from point_env import PointEnv

    cfg = tiny_cfg("point", "sacgmm", sensor=False, episode_steps=8, window=4, noise=0.05)
    program = trainer.build(cfg, PointEnv(**cfg.env_overrides()), skill)
    ts = program.init(jax.random.key(0))
    assert float(ts.best_success) == -1.0
    group = run_lib.SingleRun(program, program.chunk, jax.random.key(1))
    agents = []
    for i, success in enumerate([0.5, 0.2, 0.5, 0.1]):
        agent = ts.agent.replace(params=jax.tree.map(lambda x: x + i, ts.agent.params),
                                 state_stats=jax.tree.map(lambda x: x + i, ts.agent.state_stats))
        ts = group.keep_best(ts.replace(agent=agent, decisions=ts.decisions + 4), [{"success": success}])
        agents.append(agent)
    assert (float(ts.best_success), int(ts.best_decisions)) == (0.5, 12)
    best = trainer.best_agent(ts)
    for got, want in zip(jax.tree.leaves((best.params, best.state_stats)),
                         jax.tree.leaves((agents[2].params, agents[2].state_stats))):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(jax.tree.leaves(best.opt_state)[0], jax.tree.leaves(ts.agent.opt_state)[0])
    # The final episodes score it: its own evaluation, or the last policy's record where it is the last.
    k = jax.random.key(2)
    scored = run_lib._evaluate(program, best, k, 4)
    picked = run_lib.selected_record(lambda: run_lib._evaluate(program, best, k, 4), {"unused": True}, 16, 12, 0.5)
    assert {key: picked[key] for key in scored} == scored
    assert (picked["policy_decisions"], picked["eval_success"]) == (12, 0.5)
    final = {"success": 1.0}
    assert run_lib.selected_record(lambda: pytest.fail("evaluated again"), final, 12, 12, 0.5)["success"] == 1.0


def _records(path):
    drop = {"chunk_s", "env_steps_per_s"}
    return [{k: v for k, v in json.loads(line).items() if k not in drop}
            for line in (path / "metrics.jsonl").read_text().splitlines()]


def test_same_seed_same_metrics_and_resume_equals_uninterrupted(lever_program, tmp_path):
    cfg = lever_program.cfg
    full = run_lib.run(cfg, tmp_path / "a", progress=False, program=lever_program)
    again = run_lib.run(cfg, tmp_path / "b", progress=False, program=lever_program)
    assert _records(tmp_path / "a") == _records(tmp_path / "b")
    # Killed after the first chunk (its checkpoint is on disk), then resumed.
    part = run_lib.run(cfg, tmp_path / "c", progress=False, program=lever_program, stop_after_chunks=1)
    assert part["stopped_early"]
    resumed = run_lib.run(cfg, tmp_path / "c", progress=False, program=lever_program, resume=True)
    assert _records(tmp_path / "c") == _records(tmp_path / "a")
    assert resumed["final"] == full["final"] == again["final"]
    assert resumed["selected"] == full["selected"] == again["selected"]
    evals = [(r["decisions"], r["success"]) for r in _records(tmp_path / "a") if r["kind"] == "eval"]
    best = max(s for _, s in evals)
    assert full["selected"]["eval_success"] == best
    assert full["selected"]["decisions"] == max(d for d, s in evals if s == best)


def test_nan_loss_stops_with_message_and_keeps_checkpoint(lever_program, tmp_path):
    import dataclasses

    def nan_chunk(ts, learn):
        ts, metrics = lever_program.chunk(ts, learn)
        return ts, {**metrics, "critic_loss": metrics["critic_loss"] * np.nan}

    calls = {"n": 0}

    def flaky(ts, learn):
        calls["n"] += int(learn)
        return lever_program.chunk(ts, learn) if calls["n"] <= 1 else nan_chunk(ts, learn)

    program = dataclasses.replace(lever_program, chunk=flaky)
    with pytest.raises(run_lib.TrainingDiverged, match=r"critic_loss became NaN/inf .* after decision 2"):
        run_lib.run(lever_program.cfg, tmp_path, progress=False, program=program)
    from sacgmm_jax.experiment import checkpoint

    assert checkpoint.manager(tmp_path / "checkpoints").latest_step() == 2


def test_restoring_a_checkpoint_of_another_structure_names_the_problem(tmp_path):
    from sacgmm_jax.experiment import checkpoint

    mngr = checkpoint.manager(tmp_path)
    checkpoint.save(mngr, 3, {"a": np.zeros(2), "b": np.ones(3)})
    step, back = checkpoint.restore_latest(mngr, {"a": np.ones(2), "b": np.zeros(3)})
    assert step == 3 and np.array_equal(back["b"], np.ones(3))
    with pytest.raises(ValueError, match=r"no checkpoint in .* reads back as this training state .*3: "):
        checkpoint.restore_latest(mngr, {"a": np.ones(2), "b": np.zeros(3), "c": np.zeros(1)})


def test_the_error_label_rides_beside_the_transition_and_only_with_an_image(skill):
    """`sac.error_prediction` > 0: each stored transition carries the observed target's error
    (cm) of its episode, outside the obs the policy acts on; without an image the weight changes
    nothing (no latent to teach), bit for bit."""
    import dataclasses

    from point_env import PointEnv

    def program(sensor, weight):
        cfg = tiny_cfg("point", "sacgmm", sensor=sensor, noise=0.02, num_envs=4, chunk_iterations=2,
                       sac=dataclasses.replace(TINY_SAC, error_prediction=weight))
        return trainer.build(cfg, PointEnv(**cfg.env_overrides()), skill)

    labelled = program(True, 1.0)
    ts0 = labelled.init(jax.random.key(0))
    ts, metrics = labelled.chunk(ts0, True)
    assert set(ts.obs) == {"state", "image"}
    b, env0 = jax.device_get((ts.buffer.data, ts0.env))
    error = 100.0 * (env0.info["target_obs"] - env0.info["target_true"])
    np.testing.assert_allclose(b.label[:4], error, rtol=1e-6)   # the first iteration's 4 rows
    assert np.abs(error).max() > 0.5   # 2 cm noise, in cm
    assert np.isfinite(float(metrics["error_prediction_loss"]))

    params = []
    for weight in (0.0, 1.0):
        plain = program(False, weight)
        ts = plain.chunk(plain.init(jax.random.key(0)), True)[0]
        assert ts.buffer.data.label is None
        params.append(jax.device_get(ts.agent.params))
    assert jax.tree.all(jax.tree.map(np.array_equal, *params))


@pytest.mark.parametrize("env_name", ["peg", "lever", "door"])
def test_every_env_gives_the_error_label(env_name):
    # the label reads only the env API's keys (obs["target"], info["target_true"]); traced, not run
    from sacgmm_jax.refine import agents

    env = envs.make(env_name, image_size=16)
    shape = jax.eval_shape(lambda k: agents.target_error(env.reset(k)), jax.random.key(0))
    assert shape.shape == (agents.ERROR_LABEL_DIM,)


@pytest.mark.parametrize("time_aware", [False, True])
def test_time_aware_state_and_time_limit_terminal(skill, time_aware):
    """With time_aware the SAC state ends with the fraction of the episode left and a time-limit
    transition is stored as terminal; without, the state has no clock and the limit bootstraps."""
    from point_env import PointEnv

    cfg = tiny_cfg("point", "sacgmm", sensor=False, episode_steps=8, window=4, time_aware=time_aware,
                   num_envs=4, chunk_iterations=3, noise=0.05)
    program = trainer.build(cfg, PointEnv(**cfg.env_overrides()), skill)
    ts = program.chunk(program.init(jax.random.key(0)), False)[0]
    n = int(ts.buffer.size)
    b = jax.device_get(ts.buffer.data)
    state, nxt = b.obs["state"][:n], b.next_obs["state"][:n]
    assert state.shape[-1] == 3 + time_aware  # the pose relative to the observed target (+ the clock)
    truncated, terminated = b.truncated[:n], b.terminated[:n]
    assert truncated.any()  # 8-step episodes, 4-step windows, 12 steps per env
    if time_aware:
        np.testing.assert_allclose(state[:4, -1], 1.0)           # first decision of each episode
        np.testing.assert_allclose(nxt[truncated, -1], 0.0)      # the limit's next state: no time left
        assert terminated[truncated].all()
    else:
        assert not terminated[truncated].any()
