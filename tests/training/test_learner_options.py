"""The learner-only options of docs/training.md, "Learning that holds": critic gradient
clipping per network and the critics' reward scale."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.task import TaskConfig
from training.config import TrainConfig, TrainConfigError
from training.networks import StackedMLP
from training.run import open_run


@settings(max_examples=25, deadline=None)
@given(groups=st.integers(1, 5), max_norm=st.floats(1e-3, 10.0), seed=st.integers(0, 1000))
def test_per_group_clipping_equals_torch_clipping_each_network_alone(
        groups: int, max_norm: float, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    net = StackedMLP(groups, [4, 8, 1], generator=gen)
    x = torch.randn(groups, 16, 4, generator=gen)
    (net(x) ** 3).sum().backward()
    expected = []
    for g in range(groups):  # oracle: torch's own clip_grad_norm_ on network g alone
        grads = [p.grad[g].clone().requires_grad_(False) for p in net.parameters()]
        params = [torch.zeros_like(gr, requires_grad=True) for gr in grads]
        for p, gr in zip(params, grads, strict=True):
            p.grad = gr
        torch.nn.utils.clip_grad_norm_(params, max_norm)
        expected.append([p.grad for p in params])
    net.clip_grad_norm_per_group_(max_norm)
    for g in range(groups):
        for p, e in zip(net.parameters(), expected[g], strict=True):
            torch.testing.assert_close(p.grad[g], e, rtol=1e-5, atol=1e-7)
        norm = torch.sqrt(sum((p.grad[g] ** 2).sum() for p in net.parameters()))
        assert float(norm) <= max_norm * (1 + 1e-5)


@pytest.mark.parametrize(("field", "value"), [("reward_scale", 0.0), ("reward_scale", -1.0),
                                               ("critic_grad_clip", -0.1)])
def test_bad_learner_options_are_refused_in_one_line(field: str, value: float) -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(**{field: value})
    assert field in str(err.value) and "\n" not in str(err.value)


def test_reward_scale_changes_what_the_critics_see_not_the_returns(tmp_path: Path) -> None:
    import numpy as np

    from training.run import collect, training_env_fn

    task = TaskConfig(n_pursuers=2, n_evaders=2)
    rows = {}
    for scale in (1.0, 0.01):
        cfg = TrainConfig(episodes=4, num_envs=4, warmup_steps=10_000, batch_size=8,
                          reward_scale=scale)
        run = open_run((task, cfg), tmp_path / f"s{scale}", 0, None, None, None, None)
        env = training_env_fn(cfg)(task, cfg.num_envs, 5)
        obs = env.reset()
        for _ in range(60):
            obs = collect(run, env, obs)
        rows[scale] = (run.state.buffer.rew[: run.state.buffer.size].numpy().copy(),
                       list(run.state.recent_returns))
    np.testing.assert_allclose(rows[0.01][0], rows[1.0][0] * 0.01, rtol=1e-6)
    assert len(rows[1.0][1]) == len(rows[0.01][1])
    for a, b in zip(rows[1.0][1], rows[0.01][1], strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("value", [1.0, -0.1, 1.5])
def test_average_last_outside_0_1_is_refused(value: float) -> None:
    with pytest.raises(TrainConfigError, match="average_last"):
        TrainConfig(average_last=value)


@pytest.mark.slow
def test_average_last_writes_the_mean_of_the_late_snapshots(tmp_path: Path) -> None:
    import json

    from training.run import train

    cfg = TrainConfig(episodes=12, batch_size=32, replay_size=300, hidden=(8,), num_envs=4,
                      warmup_steps=64, updates_per_step=0.25, eval_every=4, eval_episodes=2,
                      checkpoint_every=4, algo="matd3", average_last=0.5)
    summary = train((TaskConfig(max_steps=20), cfg), tmp_path / "run", seed=0, progress=False)
    run = tmp_path / "run"
    # the last half of 12 episodes: the policies evaluated at episodes 8 and 12
    assert summary["final_eval"]["averaged_episodes"] == [8, 12]
    assert summary["last_eval"]["episode"] == 12
    assert json.loads((run / "run.json").read_text())["final_eval"]["averaged_episodes"] == [8, 12]
    snaps = [torch.load(run / "snapshots" / f"policy_ep{e:06d}.pt", weights_only=True)
             for e in (8, 12)]
    final = torch.load(run / "policy.pt", weights_only=True)
    for key, value in final["actor"].items():
        torch.testing.assert_close(value, (snaps[0]["actor"][key] + snaps[1]["actor"][key]) / 2)
    assert final["episode"] == 12 and final["leader"] == snaps[1]["leader"]
    from training.evaluate import load_policy

    load_policy(run / "policy.pt", TaskConfig(max_steps=20))  # an ordinary policy file
