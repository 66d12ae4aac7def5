"""BenchMARL's MAPPO on VMAS simple_spread, as `afford bench train --peer benchmarl` runs
it: 5 agents, 2 x 64 MLP actor and critic (shared parameters, as ours), discrete
actions, and our PPO iteration's shape (environments x steps per environment collected,
epochs over the batch, minibatches per epoch), since the work per env step differs
otherwise. The figure is env steps per second of a full iteration (collection, training,
the weights handed back to the collector): the time between one batch's arrival and the
next's, median over the iterations after the first. Benchmark-only: BenchMARL, TorchRL,
TensorDict and VMAS come from requirements-bench.txt.
"""

from __future__ import annotations

import tempfile
import time


def available() -> str | None:
    """None when BenchMARL can run here, else what is missing (one line)."""
    try:
        import benchmarl  # noqa: F401
        import vmas  # noqa: F401
    except ImportError as exc:
        return f"{exc.name} is not installed (pip install -r requirements-bench.txt)"
    return None


def _clock():
    """A BenchMARL callback noting when each batch arrives (a module-level class: BenchMARL
    pickles its callbacks)."""
    from benchmarl.experiment.callback import Callback

    global _Clock
    if "_Clock" not in globals():

        class _Clock(Callback):
            def __init__(self):
                super().__init__()
                self.arrivals: list[tuple[float, float]] = []  # (when, seconds `between` took then)
                self.between = None

            def on_batch_collected(self, batch):
                import torch

                arrival = time.perf_counter()
                if self.between is not None:
                    threads = torch.get_num_threads()  # (our trainer sets its own)
                    self.between()
                    torch.set_num_threads(threads)
                self.arrivals.append((arrival, time.perf_counter() - arrival))

        _Clock.__qualname__ = "_Clock"
    return _Clock()


def run(envs: int, rollout: int, epochs: int, minibatches: int, lr: float, iterations: int, agents: int = 5,
        threads: int | None = None, between=None) -> dict:  # fmt: skip
    """BenchMARL's env steps per second, on `threads` torch threads where given. `between`,
    where given, runs at each batch's arrival (one iteration of ours: the two then alternate,
    in the same minutes of a machine whose speed drifts); its seconds are taken out of
    BenchMARL's gaps."""
    import torch
    from benchmarl.algorithms import MappoConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    clock = _clock()
    frames = envs * rollout
    with tempfile.TemporaryDirectory(prefix="afford-benchmarl-") as folder:
        config = ExperimentConfig.get_from_yaml()
        for key, value in {
            "sampling_device": "cpu", "train_device": "cpu", "buffer_device": "cpu", "prefer_continuous_actions": False,
            "lr": lr, "gamma": 0.99, "max_n_iters": iterations + 2, "max_n_frames": None,
            "on_policy_collected_frames_per_batch": frames, "on_policy_n_envs_per_worker": envs,
            "on_policy_n_minibatch_iters": epochs, "on_policy_minibatch_size": -(-frames // minibatches),
            "evaluation": False, "render": False, "loggers": [], "create_json": False, "save_folder": folder,
            "checkpoint_interval": 0, "checkpoint_at_end": False,
        }.items():  # fmt: skip
            setattr(config, key, value)
        task = VmasTask.SIMPLE_SPREAD.get_from_yaml()
        task.config["n_agents"] = agents
        model = MlpConfig.get_from_yaml()
        model.num_cells = [64, 64]
        experiment = Experiment(
            task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=model, critic_model_config=model,
            seed=0, config=config, callbacks=[clock],
        )  # fmt: skip
        clock.between = between  # (set after the experiment has pickled its callbacks)
        if threads is not None:
            torch.set_num_threads(threads)
        experiment.run()
    arrivals = clock.arrivals
    gaps = sorted(b - a - spent for (a, spent), (b, _) in zip(arrivals[1:], arrivals[2:]))  # the first iteration warms up
    seconds = gaps[len(gaps) // 2]
    return {"env_steps_per_s": frames / seconds, "iteration_s": seconds, "env_steps_per_iteration": frames,
            "iterations_timed": len(gaps), "agents": agents}  # fmt: skip
