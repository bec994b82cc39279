"""Does more training, or a reward decoder, teach a saved DTSInfer's task encoder what its own buffer holds? Cited by
``docs/results.md``.

Usage: ``python -m benchmarks.studies.offline_encoder_training CHECKPOINT.zip REPLAY_BUFFER.pkl --env ENV_ID
[--env-kwargs JSON] [--task-dims START:STOP] [--reward-decoder-weight 1.0] [--steps 5000]
[--out benchmarks/results/offline_encoder_training.json]``

Offline, no new data: a run's checkpoint (``reproduce`` writes ``checkpoints/checkpoint_N_steps.zip`` and
``checkpoint_replay_buffer_N_steps.pkl``) is rebuilt with its own hyperparameters and ``--reward-decoder-weight``
(the auxiliary ``r ~ f(s, a, s', z_c)`` of :meth:`~sb3_dtsinfer.common.task_encoder.TaskEncoder.reward_loss`; 0: the
run's own losses only), its networks loaded (a new decoder starts fresh, the optimisers too), and trained for
``--steps`` gradient steps of DTSInfer's ``train`` on the buffer. Every 1000 steps, and before, the task parameters
are read back (:func:`~sb3_dtsinfer.common.evaluation.task_readout_r2`) from the posterior means of the contexts
that training samples from the buffer, for every training task with data and, as the evaluations' 30-task
read-outs, averaged over 20 random 30-task subsets; also the L1 norm of the task parameters (on Ant-Goal the goal's
distance from the start); ``--task-dims`` reads back only those entries of ``task_to_array`` (Meta-World reach:
``3:6``, the goal without the object's start). Three draws of contexts each. The curve is merged into ``--out`` under
``<env>/<seed folder>/<checkpoint> reward_decoder_weight=<weight>`` (``--run-name`` replaces the first part).
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

from benchmarks.common import RESULTS, base_parser, parse_args, write_result
from benchmarks.studies.pointnav_fidelity import training_posteriors
from sb3_dtsinfer import DTSInfer
from sb3_dtsinfer.common.evaluation import task_readout_r2

#: Constructor arguments not carried over from the checkpoint.
NOT_CARRIED = {"self", "policy", "env", "device", "seed", "verbose", "tensorboard_log", "_init_setup_model"}
#: Policy keywords that DTSInfer sets itself.
SET_BY_DTSINFER = {"use_task_inference", "use_state_inference"}


def rebuilt_model(
    checkpoint: Path, env_id: str, reward_decoder_weight: float, env_kwargs: dict[str, Any] | None = None
) -> DTSInfer:
    """A DTSInfer with the checkpoint's hyperparameters, ``reward_decoder_weight`` and the checkpoint's networks.

    :param checkpoint: the run's model zip
    :param env_id: the env
    :param reward_decoder_weight: the weight of the reward decoder's loss (0: none)
    :param env_kwargs: ``gym.make`` keyword arguments of the env
    """
    saved = DTSInfer.load(checkpoint, device="cpu")
    names = set(inspect.signature(DTSInfer.__init__).parameters) - NOT_CARRIED
    kwargs = {name: getattr(saved, name) for name in names if hasattr(saved, name)}
    kwargs["policy_kwargs"] = {k: v for k, v in saved.policy_kwargs.items() if k not in SET_BY_DTSINFER}
    kwargs["reward_decoder_weight"] = reward_decoder_weight
    model = DTSInfer("MlpPolicy", gym.make(env_id, **(env_kwargs or {})), **kwargs, seed=0, device="cpu")
    missing, unexpected = model.policy.load_state_dict(saved.policy.state_dict(), strict=False)
    if unexpected or any(not key.startswith("task_encoder.reward_decoder.") for key in missing):
        raise ValueError(f"The rebuilt policy does not match the checkpoint's: missing {missing}, extra {unexpected}")
    model.num_timesteps = saved.num_timesteps
    return model


def buffer_readout(model: DTSInfer, task_arrays: np.ndarray, n_draws: int = 3) -> dict[str, float]:
    """Mean read-out R^2 of the tasks (and of their L1 norms) from posteriors of the buffer's own contexts.

    :param model: the rebuilt model, with the run's replay buffer loaded
    :param task_arrays: ``(n_train_tasks, task_dim)`` parameters of every training task
    :param n_draws: context draws (:func:`benchmarks.studies.pointnav_fidelity.training_posteriors`, as a gradient
        step draws them)
    :return: the read-outs, averaged over the draws
    """
    task_ids = np.flatnonzero(model.replay_buffer.context.sizes > 0)
    targets = {"task": task_arrays[task_ids], "task_l1_norm": np.abs(task_arrays[task_ids]).sum(1, keepdims=True)}
    subsets = [np.random.default_rng(index).choice(len(task_ids), 30, replace=False) for index in range(20)]
    scores: dict[str, list[float]] = {f"{name}{suffix}": [] for name in targets for suffix in ("", "_30_tasks")}
    for _ in range(n_draws):
        with th.no_grad():
            means = training_posteriors(model, task_ids).mean.cpu().numpy()
        for name, target in targets.items():
            scores[name].append(task_readout_r2(means, target))
            scores[f"{name}_30_tasks"].append(np.mean([task_readout_r2(means[s], target[s]) for s in subsets]))
    return {name: round(float(np.mean(values)), 3) for name, values in scores.items()}


def main() -> None:
    parser = base_parser(__doc__, RESULTS / "offline_encoder_training.json")
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("replay_buffer", type=Path)
    parser.add_argument("--env", required=True)
    parser.add_argument(
        "--env-kwargs", type=json.loads, default={}, help='gym.make keywords, e.g. {"task_name": "reach-v3"}'
    )
    parser.add_argument("--task-dims", default=":", help="START:STOP of task_to_array to read back (default all)")
    parser.add_argument("--reward-decoder-weight", type=float, default=0.0)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument(
        "--run-name",
        default=None,
        help="the record's run name (default <env>/<seed folder>/<checkpoint>, as reproduce lays out)",
    )
    args = parse_args(parser)
    th.manual_seed(0)
    model = rebuilt_model(args.checkpoint, args.env, args.reward_decoder_weight, args.env_kwargs)
    model.load_replay_buffer(args.replay_buffer)
    model.set_logger(configure(None, []))
    tasks = gym.make(args.env, **args.env_kwargs).unwrapped
    dims = slice(*(int(bound) if bound else None for bound in args.task_dims.split(":")))
    task_arrays = np.array([tasks.task_to_array(task)[dims] for task in tasks.train_tasks])
    curve = [{"steps": 0, **buffer_readout(model, task_arrays)}]
    print(curve[-1], flush=True)
    for done in range(1000, args.steps + 1, 1000):
        model.train(1000, model.batch_size)
        losses = {key.split("/")[-1]: round(float(value), 3) for key, value in model.logger.name_to_value.items()}
        curve.append({"steps": done, **buffer_readout(model, task_arrays), **losses})
        print(curve[-1], flush=True)
    run = args.run_name or (
        f"{args.checkpoint.parent.parent.parent.name}/{args.checkpoint.parent.parent.name}/{args.checkpoint.stem}"
    )
    dims_label = "" if args.task_dims == ":" else f" task_dims={args.task_dims}"
    key = f"{run} reward_decoder_weight={args.reward_decoder_weight}{dims_label}"
    write_result(args.out, {"env": args.env, "curve": curve}, args, key=key)


if __name__ == "__main__":
    main()
