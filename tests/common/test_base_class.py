"""MetaRLAlgorithm: training contexts like acting ones, the inner loops, seeds, fine-tuning, devices, logging."""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_dtsinfer import PEARL, DTSInfer, MetaEvalCallback, evaluate_adaptation
from sb3_dtsinfer.common import base_class
from sb3_dtsinfer.common.env_utils import as_vec_env
from sb3_dtsinfer.common.task_encoder import context_rows

POINT = "MultiTaskPointNav-v0"


def adapted_episode_latents(model: DTSInfer, n_episodes: int = 2) -> list[list[th.Tensor]]:
    """The acting latent at every step of each adaptation episode on one held-out goal."""
    latents: list[list[th.Tensor]] = [[] for _ in range(n_episodes)]
    original_predict = model.predict

    def recording_predict(obs: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, object]:
        episode = int(model.task_posterior.n_transitions[0]) // 200
        latents[episode].append(model.policy.task_latent.clone())
        return original_predict(obs, deterministic=deterministic)

    model.predict = recording_predict  # type: ignore[method-assign]
    try:
        evaluate_adaptation(model, gym.make(POINT), n_episodes, tasks=[{"goal": (0.5, -0.5)}])
    finally:
        del model.predict
    return latents


@pytest.mark.parametrize(("test_context_update", "distinct_per_episode"), [(None, 1), ("step", 200)])
def test_test_context_update_sets_how_meta_test_reinfers(
    tiny_kwargs, tmp_path: Path, test_context_update: str | None, distinct_per_episode: int
) -> None:
    """Trained with episode updates, tested with step updates: the latent follows every transition (the first
    episode's too, from the prior on), where episode updates hold it for the whole episode."""
    model = DTSInfer(POINT, **tiny_kwargs(test_context_update=test_context_update, learning_starts=100))
    model.learn(200)
    assert model.task_posterior.context_update == "episode", "training collects with context_update"
    first, second = adapted_episode_latents(model)
    for latents in (first, second):
        assert len({tuple(z.flatten().tolist()) for z in latents}) == distinct_per_episode
    assert model.task_posterior.context_update == "episode", "evaluation leaves training's posterior"
    model.save(tmp_path / "model.zip")
    assert DTSInfer.load(tmp_path / "model.zip").adaptation_context_update == (test_context_update or "episode")


def test_dtsinfer_reinfers_after_every_step_at_meta_test_by_default(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs())
    assert (model.context_update, model.adaptation_context_update) == ("episode", "step")
    assert DTSInfer(POINT, **tiny_kwargs(test_context_update=None)).adaptation_context_update == "episode"


def test_context_capacity_is_one_visit_by_default(tiny_kwargs) -> None:
    assert DTSInfer(POINT, **tiny_kwargs(episodes_per_task=3)).context_capacity == 3 * 200
    assert DTSInfer(POINT, **tiny_kwargs(context_capacity=50)).context_capacity == 50


def test_acting_context_sizes_are_whole_episodes_or_any_step(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs(learning_starts=800))
    model.learn(800)  # random actions, two visits of two episodes
    sizes = model.replay_buffer.context.sizes
    full = np.flatnonzero(sizes == 400)
    assert len(full) >= 1
    drawn = np.concatenate([model.acting_context_sizes(full) for _ in range(50)])
    assert set(drawn.tolist()) == {200, 400}, "after one or two whole episodes, as the agent acts"
    model.replay_buffer.context.sizes[full[0]] = 150
    assert model.acting_context_sizes(full[:1]).tolist() == [150], "a visit in its first episode: what it has"
    model.replay_buffer.context.sizes[full[0]] = 400
    model.context_update = "step"
    steps = np.concatenate([model.acting_context_sizes(full[:1]) for _ in range(200)])
    assert steps.min() >= 0 and steps.max() <= 400 and len(set(steps.tolist())) > 50, "any step of the visit"


@pytest.mark.parametrize("context_batch_size", [400, 16])
def test_training_posterior_is_the_posterior_of_the_visit_prefix(tiny_kwargs, context_batch_size: int) -> None:
    """With every prefix transition drawn it is exactly the acting posterior; with fewer, each counts k / drawn."""
    model = DTSInfer(POINT, **tiny_kwargs(learning_starts=400, context_batch_size=context_batch_size))
    model.learn(400)
    task = np.flatnonzero(model.replay_buffer.context.sizes == 400)[:1]
    model.acting_context_sizes = lambda task_ids: np.full(len(task_ids), 200)  # type: ignore[method-assign]
    with th.no_grad():
        posterior = model.sample_batch_posterior(task)
        mean, variance = posterior.mean, posterior.variance
        store = model.replay_buffer.context
        obs, actions, next_obs, _, rewards = (th.as_tensor(field) for field in store.gather(task, np.arange(200)[None]))
        exact = model.policy.task_encoder.posterior(context_rows(obs, actions, rewards, next_obs))
        exact_variance = exact.variance
    if context_batch_size >= 200:
        th.testing.assert_close(mean, exact.mean)
        th.testing.assert_close(variance, exact_variance)
    else:  # same order of precision as the 200 transitions, not as 16 of them
        ratio = (1 / variance - 1) / (1 / exact_variance - 1)
        assert ((ratio > 0.5) & (ratio < 2.0)).all(), ratio


def test_uniform_contexts_keep_pearl_s_sampling(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs(learning_starts=400, context_sampling="uniform", context_batch_size=8))
    model.learn(400)
    task = np.flatnonzero(model.replay_buffer.context.sizes)[:1]
    with th.no_grad():
        variance = model.sample_batch_posterior(task).variance
    assert variance.shape == (1, 3) and (variance > 0).all()
    with pytest.raises(ValueError, match="context_sampling"):
        DTSInfer(POINT, **tiny_kwargs(context_sampling="sometimes"))
    with pytest.raises(ValueError, match="needs context_sampling='visit'"):
        DTSInfer(POINT, **tiny_kwargs(context_sampling="uniform", inner_loop="paper"))


def test_paper_inner_loop_trains_on_the_visited_task_only(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs(inner_loop="paper", learning_starts=200))
    sampled: list[tuple[set[int], int]] = []
    sample = model.sample_meta_batch

    def recording(batch_size: int):
        task_ids, per_task, batch = sample(batch_size)
        sampled.append((set(task_ids.tolist()), int(model.task_schedule.task_ids[0])))
        return task_ids, per_task, batch

    model.sample_meta_batch = recording  # type: ignore[method-assign]
    model.learn(1000)
    on_visited = [tasks == {visited} for tasks, visited in sampled]
    assert len(sampled) == 800 and sum(on_visited) >= 800 - 3, "only the visit's task (but at a visit's first step)"
    assert len({visited for _, visited in sampled}) >= 2, "the inner loop follows the visits"
    with pytest.raises(ValueError, match="inner_loop"):
        DTSInfer(POINT, **tiny_kwargs(inner_loop="sometimes"))


def test_streams_are_independent_and_the_schedule_is_saved(tiny_kwargs, tmp_path: Path) -> None:
    model = DTSInfer(POINT, **tiny_kwargs())
    fresh = DTSInfer(POINT, **tiny_kwargs())
    assert model.replay_buffer.rng.random() != model.task_schedule.rng.random(), "two streams, not one twice"
    model.learn(400)
    model.save(tmp_path / "model.zip")
    loaded = DTSInfer.load(tmp_path / "model.zip", env=gym.make(POINT))
    assert loaded.task_schedule.rng.bit_generator.state == model.task_schedule.rng.bit_generator.state
    assert loaded.task_schedule.rng.bit_generator.state != fresh.task_schedule.rng.bit_generator.state
    assert loaded.task_schedule.rng.integers(1000) == model.task_schedule.rng.integers(1000)


def test_same_seed_same_evaluation_curve(tiny_kwargs) -> None:
    curves = []
    for _ in range(2):
        model = DTSInfer(POINT, **tiny_kwargs())
        callback = MetaEvalCallback(POINT, eval_freq=150, n_episodes=2, n_tasks=3, verbose=0)
        model.learn(300, callback=callback)
        curves.append(np.array(callback.evaluations_results))
    assert curves[0].shape == (2, 3, 2)
    np.testing.assert_array_equal(curves[0], curves[1])


@pytest.mark.parametrize("context_update", ["episode", "step"])
def test_exploration_episodes_act_on_fresh_prior_samples(tiny_kwargs, context_update: str) -> None:
    """As the reference's sampler, each exploring episode draws its own prior sample and keeps it to its end."""
    model = DTSInfer(POINT, **tiny_kwargs(context_update=context_update))
    model.learn(300)
    env = gym.make(POINT)
    tasks = env.unwrapped.test_tasks[:3]
    latents: list[th.Tensor] = []
    refresh = model.refresh_acting_latent

    def recording_refresh() -> None:
        refresh()
        latents.append(model.policy.task_latent.clone())

    model.refresh_acting_latent = recording_refresh
    model.run_adaptation_episodes(as_vec_env(env), tasks[:1], 2, True, True, exploration_episodes=2)
    assert len(latents) == 2, "exploring episodes refresh only when they start"
    assert not th.equal(latents[0], latents[1]), "a fresh prior sample per exploring episode"
    model.refresh_acting_latent = refresh
    result = evaluate_adaptation(model, env, n_episodes=3, tasks=tasks, exploration_episodes=2)
    assert result.exploration_episodes == 2 and result.adapted_mean == pytest.approx(result.returns[:, 2].mean())
    with pytest.raises(ValueError, match="exploration_episodes"):
        evaluate_adaptation(model, env, n_episodes=2, tasks=tasks, exploration_episodes=2)


def test_fine_tuning_adapts_the_networks_and_evaluation_puts_them_back(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs())
    model.learn(300)
    env = gym.make(POINT)
    task = env.unwrapped.test_tasks[0]
    before = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    n_updates = model._n_updates
    evaluate_adaptation(model, env, n_episodes=2, tasks=[task], fine_tune_steps=5)
    for name, tensor in model.policy.state_dict().items():
        th.testing.assert_close(tensor, before[name], rtol=0, atol=0, msg=f"{name} is put back")
    assert model._n_updates == n_updates
    model.adapt(env, n_episodes=2, task=task, gradient_steps=5)
    assert model._n_updates == n_updates + 5
    assert any(not th.equal(tensor, before[name]) for name, tensor in model.policy.state_dict().items())
    with pytest.raises(ValueError, match="gradient_steps"):
        model.adapt(env, n_episodes=1, gradient_steps=-1)


def test_acting_latent_follows_the_policy_device(tiny_kwargs, tmp_path: Path) -> None:
    model = DTSInfer(POINT, **tiny_kwargs())
    model.save(tmp_path / "model.zip")
    for candidate in (model, DTSInfer.load(tmp_path / "model.zip")):
        policy = candidate.policy.to("meta")
        assert policy.task_latent.device.type == "meta"
        policy.set_task_latent(th.ones(1, 3))
        assert policy.task_latent.device.type == "meta"
        actions = policy._predict(th.zeros(4, 2, device="meta"), deterministic=True)
        assert actions.shape == (4, 2) and actions.device.type == "meta"


def test_two_envs_never_visit_the_same_task_at_once(tiny_kwargs) -> None:
    env = make_vec_env(POINT, n_envs=2, seed=0)
    model = DTSInfer("MlpPolicy", env, **tiny_kwargs(episodes_per_task=1))
    visits: list[tuple[tuple, tuple]] = []

    def record(locals_: dict, _globals: dict) -> bool:
        if locals_["dones"].all():
            visits.append(tuple(tuple(info["task"]["goal"]) for info in locals_["infos"]))
        return True

    model.learn(200 * 6, callback=record)
    assert len(visits) == 3 and all(first != second for first, second in visits)


def test_rank_one_factors_train_adapt_and_survive_save_load(tiny_kwargs, tmp_path: Path) -> None:
    policy_kwargs = {**tiny_kwargs()["policy_kwargs"], "task_factor": "rank_one"}
    model = DTSInfer(POINT, **tiny_kwargs(policy_kwargs=policy_kwargs))
    assert model.policy.task_encoder.factor == "rank_one"
    model.learn(300)
    env = gym.make(POINT)
    model.adapt(env, n_episodes=1, task=env.unwrapped.test_tasks[0])
    covariance = model.task_posterior.gaussian().covariance[0]
    assert covariance[0, 1].abs() > 0 and model.policy.task_latent.abs().sum() > 0, "a correlated posterior acts"
    model.save(tmp_path / "model.zip")
    loaded = DTSInfer.load(tmp_path / "model.zip")
    assert loaded.policy.task_encoder.factor == "rank_one"
    for name, tensor in model.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[name], tensor, rtol=0, atol=0)


def test_tensorboard_log_writes_events_or_names_the_extra(tiny_kwargs, tmp_path: Path) -> None:
    """``tensorboard_log`` writes event files with the ``tensorboard`` extra, and without it fails before training
    with SB3's message (the README names the extra)."""
    model = DTSInfer(POINT, tensorboard_log=str(tmp_path), **tiny_kwargs(learning_starts=50))
    if importlib.util.find_spec("tensorboard") is None:
        with pytest.raises(ImportError, match="tensorboard is not installed"):
            model.learn(100)
        assert model.num_timesteps == 0
        return
    model.learn(100)
    assert list(tmp_path.rglob("events.out.tfevents.*"))


def test_bf16_precision_autocasts_the_products_and_keeps_float32_where_it_matters(tiny_kwargs, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="precision must be one of"):
        DTSInfer(POINT, precision="fp16", **tiny_kwargs())
    model = DTSInfer(POINT, precision="bf16", **tiny_kwargs(learning_starts=100))
    seen: set[th.dtype] = set()
    model.actor.register_forward_hook(lambda module, inputs, output: seen.add(output.dtype))
    model.learn(300)
    assert seen == {th.float32, th.bfloat16}, "acting in float32, gradient steps in bfloat16"
    obs = th.randn(4, model.policy.decision_dim)
    actions = th.zeros(4, 2)
    with model.train_precision():
        assert model.actor(obs).dtype == th.bfloat16, "autocast is on in the gradient steps"
        assert all(q.dtype == th.float32 for q in model.critic(obs, actions)), "Q-values stay float32"
        assert model.critic.q1_forward(obs, actions).dtype == th.float32
        precision, _ = model.policy.task_encoder(th.randn(3, model.policy.task_encoder.context_dim))
        assert precision.dtype == th.float32, "the posterior's algebra stays float32"
    assert model.actor(obs).dtype == th.float32, "acting is float32"
    assert all(p.dtype == th.float32 and th.isfinite(p).all() for p in model.policy.parameters())
    model.save(tmp_path / "bf16")
    assert DTSInfer.load(tmp_path / "bf16").precision == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        DTSInfer.load(tmp_path / "bf16", precision="half")


@pytest.mark.parametrize("native", [True, False])
def test_bf16_warns_on_a_cpu_without_native_bfloat16_products(tiny_kwargs, monkeypatch, native: bool) -> None:
    monkeypatch.setattr(base_class, "cpu_multiplies_bf16_natively", lambda: native)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        DTSInfer(POINT, precision="float32", **tiny_kwargs())
        DTSInfer(POINT, precision="bf16", **tiny_kwargs())
    slow = [w for w in caught if "without oneDNN bfloat16 support" in str(w.message)]
    assert len(slow) == (0 if native else 1), "only bf16, and only where the CPU lacks native bfloat16 products"


def joint_gradient_norm(modules: list[th.nn.Module]) -> float:
    """The L2 norm of the gradients of every parameter of ``modules`` together."""
    gradients = [p.grad.flatten() for module in modules for p in module.parameters() if p.grad is not None]
    return float(th.cat(gradients).norm())


@pytest.mark.parametrize("algo", [DTSInfer, PEARL])
def test_max_grad_norm_clips_each_step_and_survives_save_load(
    algo, tiny_kwargs, tiny_pearl_kwargs, tmp_path: Path
) -> None:
    """The critic side (critics and encoders) and the actor step on gradients of joint norm at most
    ``max_grad_norm``; without it the same steps' norms are larger; bad values are refused."""
    make_kwargs = tiny_kwargs if algo is DTSInfer else tiny_pearl_kwargs
    norms = {}
    for max_grad_norm in (None, 1e-3):
        model = algo(POINT, **make_kwargs(learning_starts=100, max_grad_norm=max_grad_norm))
        model.learn(300)
        model.train(2, model.batch_size)
        norms[max_grad_norm] = (
            joint_gradient_norm(model._critic_side_modules()),
            joint_gradient_norm([model.actor]),
        )
    assert all(norm <= 1e-3 * (1 + 1e-4) for norm in norms[1e-3])
    assert all(norm > 1e-2 for norm in norms[None])
    model.save(tmp_path / "clipped")
    assert algo.load(tmp_path / "clipped").max_grad_norm == 1e-3
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="max_grad_norm"):
            algo(POINT, **make_kwargs(max_grad_norm=bad))
