"""`afford bench env`'s compiled world: one graph, no fallback to eager."""

from __future__ import annotations

import dataclasses

import torch


def test_the_world_step_and_observation_compile_as_one_graph():
    """fullgraph=True fails on any graph break (a branch on the data, an .item()), which
    would leave the compiled world near eager speed. The eager backend traces without
    generating code, so this is quick; the values equal the eager ones within float32
    rounding (compiled, distances and Algorithm 1's product are computed otherwise)."""
    from afford_bringup.bench.env import _observe_and_step
    from policies.mappo_config import TrainConfig
    from policies.mappo_train import TrainingWorlds

    def worlds():
        return TrainingWorlds(TrainConfig(envs=8, robots=5, targets=5), torch.Generator().manual_seed(0)).world

    actions = torch.randint(0, 5, (8, 5), generator=torch.Generator().manual_seed(1))
    compiled = torch.compile(_observe_and_step, fullgraph=True, backend="eager", dynamic=False)
    obs, done = compiled(worlds(), actions)
    ref_obs, ref_done = _observe_and_step(worlds(), actions)
    assert torch.equal(done, ref_done)
    for field in dataclasses.fields(ref_obs):
        torch.testing.assert_close(getattr(obs, field.name), getattr(ref_obs, field.name), rtol=1e-5, atol=1e-6)
