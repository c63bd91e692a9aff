"""CaT PPO: the termination probability discounts the return exactly as Eq. 5 in GAE form says.
FastPPO: one sync-free update gives rsl-rl-lib's parameters, optimizer state and learning rate."""

from __future__ import annotations

import contextlib
import importlib.util
import io
from itertools import chain
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from rsl_rl.algorithms import PPO

from warpadv.learning.ppo import (GRAPH_WARMUP_STEPS, LR_MAX, LR_MIN, CaTPPO, FastPPO, adapt_learning_rate,
                                  discounted_returns)
from warpadv.tasks import PPOCfg


def col(*v: float) -> torch.Tensor:
    return torch.tensor(v).view(-1, 1, 1)


def test_hand_computed_three_steps() -> None:
    # gamma 0.9, lambda 0.8; delta_t = r + g (1 - d_t) V' - V, A_t = delta_t + g l (1 - d_t) A_{t+1}
    #   t=2: 3 + 0.9 * 1.0 * 2.0 - 1.5             = 3.3      A2 = 3.3
    #   t=1: 2 + 0.9 * 0.5 * 1.5 - 1.0             = 1.675    A1 = 1.675 + 0.72 * 0.5 * 3.3   = 2.863
    #   t=0: 1 + 0.9 * 0.9 * 1.0 - 0.5             = 1.31     A0 = 1.31 + 0.72 * 0.9 * 2.863  = 3.165224
    returns, adv = discounted_returns(col(1, 2, 3), col(0.5, 1.0, 1.5), col(0, 0, 0), col(0.1, 0.5, 0.0),
                                      torch.tensor([[2.0]]), 0.9, 0.8)
    torch.testing.assert_close(adv.flatten(), torch.tensor([3.165224, 2.863, 3.3]))
    torch.testing.assert_close(returns.flatten(), torch.tensor([3.665224, 3.863, 4.8]))


def test_zero_probability_is_plain_gae_and_one_is_a_hard_end() -> None:
    g = torch.Generator().manual_seed(0)
    r, v, last = torch.randn(5, 3, 1, generator=g), torch.randn(5, 3, 1, generator=g), torch.randn(3, 1, generator=g)
    done = (torch.rand(5, 3, 1, generator=g) < 0.3).float()
    plain, _ = discounted_returns(r, v, done, torch.zeros_like(r), last, 0.99, 0.95)
    adv, ret = torch.zeros(3, 1), torch.zeros_like(v)
    for t in reversed(range(5)):
        nv = last if t == 4 else v[t + 1]
        delta = r[t] + 0.99 * (1 - done[t]) * nv - v[t]
        adv = delta + 0.99 * 0.95 * (1 - done[t]) * adv
        ret[t] = adv + v[t]
    torch.testing.assert_close(plain, ret)
    certain, _ = discounted_returns(r, v, torch.zeros_like(done), torch.ones_like(r), last, 0.99, 0.95)
    torch.testing.assert_close(certain, r)  # a sure termination leaves only the immediate reward


def test_fractional_probability_survives_the_rollout_storage() -> None:
    """rsl-rl stores dones as bytes; CaTPPO must keep 0.3 as 0.3 and discount with it."""
    n, steps = 4, 3
    obs = TensorDict({"policy": torch.randn(n, 5)}, batch_size=[n])
    env = SimpleNamespace(num_envs=n, num_actions=2)
    cfg = PPOCfg(num_steps_per_env=steps, actor_hidden=(8,), critic_hidden=(8,)).runner_cfg(
        {"actor": ["policy"], "critic": ["policy"]}, algorithm_class="warpadv.learning.ppo:CaTPPO")
    cfg["multi_gpu"] = None
    alg = CaTPPO.construct_algorithm(obs, env, cfg, "cpu")
    probs = torch.tensor([0.3, 0.0, 0.7, 0.5])
    for _ in range(steps):
        alg.act(obs)
        alg.process_env_step(obs, torch.ones(n), torch.zeros(n), {"termination_prob": probs})
    alg.compute_returns(obs)
    st = alg.storage
    assert st.dones.dtype == torch.uint8
    torch.testing.assert_close(alg.termination_prob[:, :, 0], probs.expand(steps, n))
    last = alg.critic(obs).detach()
    expected, _ = discounted_returns(st.rewards, st.values, st.dones.float(), alg.termination_prob, last,
                                     alg.gamma, alg.lam)
    torch.testing.assert_close(st.returns, expected)
    plain, _ = discounted_returns(st.rewards, st.values, st.dones.float(), torch.zeros_like(alg.termination_prob),
                                  last, alg.gamma, alg.lam)
    assert not torch.allclose(st.returns[:, 0], plain[:, 0]) and torch.allclose(st.returns[:, 1], plain[:, 1])


def test_time_out_bootstrap_is_discounted_by_the_survival_probability() -> None:
    """rsl-rl adds gamma V(s_t) to a timed-out step's reward; under CaT that continuation survives with (1 - delta)."""
    n = 4
    obs = TensorDict({"policy": torch.randn(n, 5)}, batch_size=[n])
    cfg = PPOCfg(num_steps_per_env=1, actor_hidden=(8,), critic_hidden=(8,)).runner_cfg(
        {"actor": ["policy"], "critic": ["policy"]}, algorithm_class="warpadv.learning.ppo:CaTPPO")
    cfg["multi_gpu"] = None
    alg = CaTPPO.construct_algorithm(obs, SimpleNamespace(num_envs=n, num_actions=2), cfg, "cpu")
    probs, time_outs = torch.tensor([0.0, 0.5, 1.0, 0.5]), torch.tensor([1.0, 1.0, 1.0, 0.0])
    alg.act(obs)
    values = alg.transition.values[:, 0].clone()
    alg.process_env_step(obs, torch.zeros(n), time_outs, {"termination_prob": probs, "time_outs": time_outs})
    torch.testing.assert_close(alg.storage.rewards[0, :, 0], alg.gamma * values * time_outs * (1 - probs))


@pytest.mark.parametrize("p", [0.0, 0.25])
def test_probability_lowers_the_return_of_positive_rewards(p: float) -> None:
    r = torch.ones(4, 1, 1)
    v = torch.zeros(4, 1, 1)
    ret, _ = discounted_returns(r, v, torch.zeros_like(r), torch.full_like(r, p), torch.zeros(1, 1), 1.0, 1.0)
    assert ret[0].item() == pytest.approx(sum((1 - p) ** k for k in range(4)))


# ---- FastPPO against rsl-rl-lib's own update, on the same data and seed ----------------------------

N_ENVS, N_STEPS = 8, 4
RND = {"weight": 1.0, "learning_rate": 1e-3, "num_outputs": 4, "predictor_hidden_dims": [8],
       "target_hidden_dims": [8], "state_normalization": True}


def _obs(g: torch.Generator) -> TensorDict:
    return TensorDict({"policy": torch.randn(N_ENVS, 5, generator=g), "critic": torch.randn(N_ENVS, 7, generator=g),
                       "rnd_state": torch.randn(N_ENVS, 3, generator=g)}, batch_size=[N_ENVS])


def _algorithm(algorithm_class: str, fast_update: bool = True, rnd: bool = False, device: str = "cpu", alter=None,
               **ppo):
    """Built by rsl-rl's own construct_algorithm, from PPOCfg.runner_cfg (then `alter`ed), with seed-fixed weights."""
    groups = {"actor": ["policy"], "critic": ["critic"], **({"rnd_state": ["rnd_state"]} if rnd else {})}
    sizes = {"num_steps_per_env": N_STEPS, "actor_hidden": (8,), "critic_hidden": (8,), "num_mini_batches": 2,
             "num_learning_epochs": 3}
    cfg = PPOCfg(**{**sizes, **ppo}, fast_update=fast_update).runner_cfg(
        groups, algorithm_class=algorithm_class, rnd_cfg=dict(RND) if rnd else None)
    cfg["multi_gpu"] = None
    if algorithm_class == "PPO" and not fast_update:
        cfg["algorithm"] = {k: v for k, v in cfg["algorithm"].items() if k not in ("fast_update", "cuda_graph", "tf32")}
        cfg["algorithm"]["class_name"] = "PPO"  # rsl-rl-lib's own class, not FastPPO with its update kept
    if alter:
        alter(cfg)
    env = SimpleNamespace(num_envs=N_ENVS, num_actions=2, unwrapped=SimpleNamespace(step_dt=0.02))
    torch.manual_seed(0)
    return PPO.construct_algorithm(_obs(torch.Generator().manual_seed(0)).to(device), env, cfg, device)


@torch.inference_mode()  # as rsl-rl's runner collects (a recurrent actor's state then carries no autograd graph)
def _rollout(alg, termination: float = 1.0, done_rate: float = 0.2) -> None:
    """A seeded rollout and its returns; `termination` scales CaT's termination probabilities (0: none)."""
    g = torch.Generator().manual_seed(1)
    torch.manual_seed(1)  # the actions' samples
    for _ in range(N_STEPS):
        obs = _obs(g).to(alg.device)
        alg.act(obs)
        rewards, dones = torch.randn(N_ENVS, generator=g), (torch.rand(N_ENVS, generator=g) < done_rate).float()
        extras = {"termination_prob": termination * torch.rand(N_ENVS, generator=g),
                  "time_outs": (torch.rand(N_ENVS, generator=g) < 0.1).float()}
        alg.process_env_step(obs, rewards.to(alg.device), dones.to(alg.device), extras)
    alg.compute_returns(_obs(g).to(alg.device))


def _rollout_and_update(alg) -> dict:
    _rollout(alg)
    torch.manual_seed(2)  # the minibatch permutation
    return alg.update()


def _assert_same_state(left, right, exact: bool = False, with_rnd: bool = True) -> None:
    """Weights, buffers, optimizer states and learning rates: within float rounding, or bit for bit."""
    slack = 0.0 if exact else 1.0
    models = [(left.actor, right.actor), (left.critic, right.critic)]
    optimizers = [(left.optimizer, right.optimizer)]
    if right.rnd and with_rnd:
        models.append((left.rnd, right.rnd))
        optimizers.append((left.rnd.optimizer, right.rnd.optimizer))
    for a, b in models:
        sd_a, sd_b = a.state_dict(), b.state_dict()
        assert sd_a.keys() == sd_b.keys()
        for k in sd_a:
            torch.testing.assert_close(sd_a[k], sd_b[k], rtol=1e-5 * slack, atol=1e-6 * slack, msg=k)
    for a, b in optimizers:
        params_a, params_b = (chain(*(g["params"] for g in o.param_groups)) for o in (a, b))
        for p_a, p_b in zip(params_a, params_b):
            s_a, s_b = a.state[p_a], b.state[p_b]
            assert float(s_a["step"]) == float(s_b["step"]) > 0
            torch.testing.assert_close(s_a["exp_avg"], s_b["exp_avg"], rtol=1e-5 * slack, atol=1e-7 * slack)
            torch.testing.assert_close(s_a["exp_avg_sq"], s_b["exp_avg_sq"], rtol=1e-5 * slack, atol=1e-9 * slack)
        assert float(a.param_groups[0]["lr"]) == pytest.approx(float(b.param_groups[0]["lr"]), rel=1e-6 * slack, abs=0)
    assert isinstance(left.learning_rate, float)
    assert left.learning_rate == right.learning_rate  # the same rule, in float64


def _trained_pair(fast_class: str, stock_class: str, rnd: bool = False, **ppo):
    fast, stock = _algorithm(fast_class, rnd=rnd, **ppo), _algorithm(stock_class, fast_update=False, rnd=rnd, **ppo)
    assert fast.fast_update and not getattr(stock, "fast_update", False)  # stock: rsl-rl's update
    for a, b in zip(fast.actor.parameters(), stock.actor.parameters()):
        assert torch.equal(a, b)
    return fast, _rollout_and_update(fast), stock, _rollout_and_update(stock)


LR_MOVES = {  # the adaptive rule over the minibatches: lr rises (kl below desired / 2) or falls (above 2 desired)
    "up": ({"desired_kl": 1e-2}, lambda lr: 1e-3 < lr < LR_MAX),
    "down": ({"desired_kl": 1e-7}, lambda lr: LR_MIN < lr < 1e-3),
    "up to the clamp": ({"desired_kl": 1.0, "learning_rate": 8e-3}, lambda lr: lr == LR_MAX),
    "down to the clamp": ({"desired_kl": 1e-7, "num_mini_batches": 4, "num_learning_epochs": 5},  # 1e-3 / 1.5^12
                          lambda lr: lr == LR_MIN),
}


@pytest.mark.parametrize("per_mini_batch, clipped_value_loss, lr_moves", [  # each flag both ways, and the clamps
    *((per_mini_batch, clipped, moves) for per_mini_batch in (False, True) for clipped in (True, False)
      for moves in ("up", "down")), (False, True, "up to the clamp"), (False, True, "down to the clamp")])
def test_fast_update_matches_rsl_rl_ppo(per_mini_batch: bool, clipped_value_loss: bool, lr_moves: str) -> None:
    ppo, lr_check = LR_MOVES[lr_moves]
    # clip_param 0.005: every case's values move past it within the update, so the value-loss clipping bites
    fast, fast_losses, stock, stock_losses = _trained_pair(
        "PPO", "PPO", normalize_advantage_per_mini_batch=per_mini_batch, use_clipped_value_loss=clipped_value_loss,
        clip_param=0.005, **ppo)
    assert type(fast) is FastPPO and type(stock) is PPO
    for alg in (fast, stock):  # PPOCfg's flags reach both algorithms
        assert alg.normalize_advantage_per_mini_batch is per_mini_batch
        assert alg.use_clipped_value_loss is clipped_value_loss
    assert lr_check(fast.learning_rate), fast.learning_rate
    _assert_same_state(fast, stock)
    assert fast_losses.keys() == stock_losses.keys() == {"value", "surrogate", "entropy"}
    for k in stock_losses:
        assert fast_losses[k] == pytest.approx(stock_losses[k], rel=1e-5, abs=1e-7)


def test_fast_update_matches_rsl_rl_with_rnd() -> None:
    fast, fast_losses, stock, stock_losses = _trained_pair("PPO", "PPO", rnd=True)
    _assert_same_state(fast, stock)
    assert fast_losses["rnd"] == pytest.approx(stock_losses["rnd"], rel=1e-5)


def test_fast_cat_ppo_matches_cat_returns_through_rsl_rl_update() -> None:
    fast, _, stock, _ = _trained_pair("warpadv.learning.ppo:CaTPPO", "warpadv.learning.ppo:CaTPPO")
    assert type(fast) is type(stock) is CaTPPO and not stock.fast_update
    torch.testing.assert_close(fast.termination_prob, stock.termination_prob)
    _assert_same_state(fast, stock)


@pytest.mark.parametrize("per_mini_batch", [False, True])
def test_cat_ppo_without_termination_gives_rsl_rls_returns_and_advantages(per_mini_batch: bool) -> None:
    """delta = 0 everywhere: rsl-rl-lib's PPO.compute_returns, its advantage normalization included."""
    cat, stock = (_algorithm(cls, fast_update=False, normalize_advantage_per_mini_batch=per_mini_batch)
                  for cls in ("warpadv.learning.ppo:CaTPPO", "PPO"))
    assert type(cat) is CaTPPO and type(stock) is PPO
    for alg in (cat, stock):
        _rollout(alg, termination=0.0)
    assert not cat.termination_prob.any()
    for column in ("returns", "advantages"):  # bit for bit: a survival of (1 - 0) discounts nothing
        torch.testing.assert_close(getattr(cat.storage, column), getattr(stock.storage, column), rtol=0, atol=0)
    normalized = abs(stock.storage.advantages.mean().item()) < 1e-6
    assert normalized is not per_mini_batch  # rsl-rl normalized over the rollout unless it does it per minibatch


GRAPH_CONSTANT_CHANGES = {  # values a captured minibatch step holds as constants: (where it lives, name, new value)
    **{name: (vars, name, value) for name, value in {
        "clip_param": 0.1, "value_loss_coef": 0.5, "entropy_coef": 0.0, "max_grad_norm": 0.5, "desired_kl": 0.02,
        "schedule": "fixed", "use_clipped_value_loss": False, "normalize_advantage_per_mini_batch": True,
        "num_mini_batches": 2}.items()},
    "Adam's betas": (lambda alg: alg.optimizer.param_groups[0], "betas", (0.8, 0.99)),
    "RND's learning rate": (lambda alg: alg.rnd.optimizer.param_groups[0], "lr", 5e-4),
}


@pytest.mark.parametrize("change", GRAPH_CONSTANT_CHANGES)
def test_a_changed_graph_constant_has_the_graph_captured_anew(change: str, monkeypatch) -> None:
    """The decision on the host, on cpu: the minibatch step runs eager, since a capture needs CUDA."""
    alg = _algorithm("PPO", rnd=True, num_learning_epochs=1, num_mini_batches=1)
    alg.use_cuda_graph = True
    monkeypatch.setattr(alg, "_graphed_step", lambda: alg._minibatch_step(alg._batch))
    alg._graph = captured = object()  # as if captured with the settings of construction
    alg.learning_rate = 5e-4  # not a constant: the graph reads the device lr, which the adaptive rule moves
    _rollout_and_update(alg)
    assert alg._graph is captured  # replayed
    where, name, value = GRAPH_CONSTANT_CHANGES[change]
    where(alg)[name] = value
    _rollout_and_update(alg)
    assert alg._graph is None and alg._warmup_steps_left == GRAPH_WARMUP_STEPS  # the next minibatch captures anew
    alg._graph = captured
    _rollout_and_update(alg)
    assert alg._graph is captured  # and that capture holds the new value


@contextlib.contextmanager
def _failing_capture(streams: list, stream: str):
    """torch.cuda.graph failing, on the capture's stream (restored only on a clean exit), naming an earlier error."""
    streams.append(stream)
    try:
        raise RuntimeError("operation not permitted when stream is capturing\nCUDA kernel errors ...")
    except RuntimeError:
        raise RuntimeError("CUDA error: operation failed due to a previous error during capture")  # noqa: B904
    yield


def test_a_failed_capture_leaves_the_update_eager_with_the_same_result(monkeypatch, capsys) -> None:
    """On cpu, CUDA stood in for: the capture fails after GRAPH_WARMUP_STEPS; torch is back on the env's stream, every
    later minibatch runs eager as a run without a graph does, and one line names the capture's first error."""
    graph, eager = (_algorithm("PPO", rnd=True, num_learning_epochs=2, num_mini_batches=4) for _ in range(2))
    graph.use_cuda_graph = True
    streams, graph_settings, use_device_steps = ["env stream"], [], graph._use_device_steps
    for where, name, stand_in in (
            (torch.cuda, "current_stream", lambda: streams[-1]), (torch.cuda, "set_stream", streams.append),
            (torch.cuda, "CUDAGraph", object),
            (torch.cuda, "graph", lambda _, stream: _failing_capture(streams, stream)),
            (graph, "_stream", lambda: "side stream"),
            (graph, "_on_side_stream", lambda: graph._minibatch_step(graph._batch)),
            (graph, "_use_device_steps", lambda: (graph_settings.append(graph.use_cuda_graph), use_device_steps()))):
        monkeypatch.setattr(where, name, stand_in)
    for _ in range(2):
        assert _rollout_and_update(graph) == _rollout_and_update(eager)
        _assert_same_state(graph, eager, exact=True)
    assert streams == ["env stream", "side stream", "env stream"]  # one capture tried, the stream restored
    assert not graph.use_cuda_graph and graph._graph is None and graph_settings == [False]
    assert [line for line in capsys.readouterr().out.splitlines() if "FastPPO" in line] == [
        "FastPPO: no CUDA graph from here, since its capture failed (RuntimeError: operation not permitted when "
        "stream is capturing)"]


def _mirror(env, obs=None, actions=None):
    """A symmetry function, in rsl-rl's signature, whose mirror image is the sample itself."""
    return (None if obs is None else torch.cat([obs, obs])), (None if actions is None else torch.cat([actions] * 2))


FALLBACKS = {  # what rsl-rl-lib's own update has and the fast one has not: the cfg change, the line's reason
    "SGD": (lambda cfg: cfg["algorithm"].update(optimizer="sgd"), "the optimizer is not Adam"),
    "symmetry": (lambda cfg: cfg["algorithm"].update(symmetry_cfg={"data_augmentation_func": _mirror,
                                                                   "use_data_augmentation": True}), "symmetry is on"),
}


@pytest.mark.parametrize("case", FALLBACKS)
def test_a_fallback_to_rsl_rls_update_says_why_once(case: str, capsys) -> None:
    alter, reason = FALLBACKS[case]
    _algorithm("PPO")
    assert "FastPPO" not in capsys.readouterr().out  # the fast update runs: nothing to say
    alg = _algorithm("PPO", alter=alter)
    assert type(alg) is FastPPO and not alg.fast_update
    assert [line for line in capsys.readouterr().out.splitlines() if "FastPPO" in line] == [
        f"FastPPO: rsl-rl-lib's own update, since {reason}"]
    _rollout_and_update(alg)  # rsl-rl's update, which says nothing more
    assert "FastPPO" not in capsys.readouterr().out


def test_a_cuda_graph_asked_for_on_cpu_says_it_is_not_used(capsys) -> None:
    alg = _algorithm("PPO", cuda_graph=True)
    assert alg.fast_update and not alg.use_cuda_graph
    assert "FastPPO: no CUDA graph, since the device is not cuda" in capsys.readouterr().out.splitlines()


def test_adaptive_rule_is_rsl_rls_including_its_clamps() -> None:
    def rsl_rl(lr: float, kl: torch.Tensor, desired: float) -> float:  # rsl_rl/algorithms/ppo.py, verbatim
        if kl > desired * 2.0:
            lr = max(1e-5, lr / 1.5)
        elif kl < desired / 2.0 and kl > 0.0:
            lr = min(1e-2, lr * 1.5)
        return lr

    desired = 0.01
    for lr in (LR_MIN, 1.2e-5, 1e-3, 8e-3, LR_MAX):
        for kl in (0.0, 1e-4, 0.004, 0.005, 0.01, 0.02, 0.021, 1.0):
            got = adapt_learning_rate(torch.tensor(lr, dtype=torch.float64), torch.tensor(kl), desired).item()
            assert got == rsl_rl(lr, torch.tensor(kl), desired), (lr, kl)  # a float32 kl, as rsl-rl compares it


def host_reads(monkeypatch, minibatches: int, alter=None) -> int:
    """How often one rollout and update read a tensor on the host."""
    alg = _algorithm("PPO", rnd=True, num_mini_batches=minibatches, num_learning_epochs=2, alter=alter)
    count = [0]
    for name in ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__"):
        original = getattr(torch.Tensor, name)

        def counted(self, *args, _original=original, **kwargs):
            count[0] += 1
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, counted)
    _rollout_and_update(alg)
    monkeypatch.undo()
    return count[0]


def test_fast_update_reads_the_host_once_per_update_not_per_minibatch(monkeypatch) -> None:
    assert host_reads(monkeypatch, 1) == host_reads(monkeypatch, 4)


def _through_bytes(saved: dict) -> dict:
    """A checkpoint as a resume reads it: written and read back, so it shares no tensor with its writer."""
    buffer = io.BytesIO()
    torch.save(saved, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=False)


def _assert_share_no_tensors(left, right) -> None:
    """Neither algorithm reads or writes the other's memory: a comparison of the two compares two states."""
    def addresses(alg) -> set[int]:
        modules = [alg.actor, alg.critic] + ([alg.rnd] if alg.rnd else [])
        optimizers = [alg.optimizer] + ([alg.rnd.optimizer] if alg.rnd else [])
        tensors = chain((v for m in modules for v in m.state_dict().values()),
                        (v for o in optimizers for s in o.state.values() for v in s.values()),
                        (g["lr"] for o in optimizers for g in o.param_groups), [getattr(alg, "_lr", None)])
        return {t.data_ptr() for t in tensors if isinstance(t, torch.Tensor)}

    shared = addresses(left) & addresses(right)
    assert not shared, f"{len(shared)} tensors shared"


@pytest.mark.parametrize("fast_update", [True, False])
def test_a_resume_through_bytes_updates_as_the_uninterrupted_run(fast_update: bool) -> None:
    """FastPPO, and rsl-rl's PPO: one update, a checkpoint loaded into a fresh object, one more update each."""
    straight, resumed = (_algorithm("PPO", fast_update=fast_update, rnd=True) for _ in range(2))
    assert type(straight) is (FastPPO if fast_update else PPO)
    _rollout_and_update(straight)
    assert straight.learning_rate != resumed.learning_rate  # the adaptive rule moved it: the load must bring it
    resumed.load(_through_bytes(straight.save()), None, strict=True)
    _assert_share_no_tensors(straight, resumed)
    _assert_same_state(straight, resumed, exact=True)
    assert _rollout_and_update(straight) == _rollout_and_update(resumed)  # the losses
    _assert_same_state(straight, resumed, exact=True)


def test_load_sets_the_device_learning_rate_that_fused_adam_reads() -> None:
    trained, fresh = (_algorithm("PPO") for _ in range(2))
    _rollout_and_update(trained)
    fresh.load(_through_bytes(trained.save()), None, strict=True)
    assert fresh.learning_rate == trained.learning_rate != 1e-3
    assert fresh.optimizer.param_groups[0]["lr"] is fresh._optimizer_lr
    assert fresh._lr.item() == trained.learning_rate  # float64, as the adaptive rule continues from it
    assert fresh._optimizer_lr.item() == torch.tensor(trained.learning_rate, dtype=torch.float32).item()


def test_checkpoints_keep_rsl_rls_format_both_ways() -> None:
    fast, _, stock, _ = _trained_pair("PPO", "PPO", rnd=True)
    saved = fast.save()
    group = saved["optimizer_state_dict"]["param_groups"][0]
    assert isinstance(group["lr"], float) and not group["fused"] and not group["capturable"]
    stock.load(_through_bytes(saved), None, strict=True)  # a fast run resumes under rsl-rl's update
    _assert_share_no_tensors(fast, stock)
    _assert_same_state(fast, stock)
    fast.load(_through_bytes(stock.save()), None, strict=True)  # and back: fused steps with the device lr again
    _assert_share_no_tensors(fast, stock)
    assert fast.optimizer.param_groups[0]["fused"] and fast.optimizer.param_groups[0]["lr"] is fast._optimizer_lr
    assert isinstance(fast.learning_rate, float) and float(fast._optimizer_lr) == pytest.approx(fast.learning_rate)
    std = fast.actor.obs_normalizer._std
    _rollout_and_update(fast)
    assert fast.actor.obs_normalizer._std is std  # a captured graph reads this storage
    torch.testing.assert_close(std, fast.actor.obs_normalizer._var.sqrt())


def test_no_fast_update_flag_gives_rsl_rls_update() -> None:
    import tyro

    from warpadv.tasks import LocomotionTask

    cfg = tyro.cli(LocomotionTask, args=["--ppo.no-fast-update"]).ppo.runner_cfg({"actor": ["policy"]})["algorithm"]
    assert cfg["class_name"] == "warpadv.learning.ppo:FastPPO" and cfg["fast_update"] is False
    kept, stock = _algorithm("warpadv.learning.ppo:FastPPO", fast_update=False), _algorithm("PPO", fast_update=False)
    assert not kept.fast_update and not kept.optimizer.param_groups[0]["fused"]
    assert _rollout_and_update(kept) == _rollout_and_update(stock)
    for a, b in zip(kept.actor.state_dict().values(), stock.actor.state_dict().values()):
        assert torch.equal(a, b)


def test_the_fast_update_leaves_the_random_stream_where_rsl_rls_does() -> None:
    """FastPPO does not sample the actions rsl-rl's update draws and discards, but it draws as many numbers: the
    next rollout's action noise (and the next permutation) stays rsl-rl's."""
    fast, stock = _algorithm("PPO", rnd=True), _algorithm("PPO", fast_update=False, rnd=True)
    states = []
    for alg in (fast, stock):
        _rollout_and_update(alg)
        states.append(torch.get_rng_state())
    assert torch.equal(*states)


def test_the_update_bench_loads_ppo_py_alone() -> None:
    """benchmarks/ppo_update_bench.py times FastPPO on a machine with torch and rsl-rl but no Warp: it loads
    warpadv/learning/ppo.py by path, which then must import nothing of warpadv."""
    path = Path(__file__).resolve().parents[1] / "warpadv" / "learning" / "ppo.py"
    spec = importlib.util.spec_from_file_location("ppo_alone", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert issubclass(module.FastPPO, PPO)
