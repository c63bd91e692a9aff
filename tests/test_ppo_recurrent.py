"""FastPPO with a recurrent actor or critic: rsl-rl-lib's recurrent update (its minibatches of env slices, its
latents over split and padded trajectories) from an RNN unrolled a step at a time, with no host sync. And the CUDA
graph of the update, feedforward and recurrent, against the eager update and rsl-rl's."""

from __future__ import annotations

from itertools import chain

import pytest
import torch
from rsl_rl.models import RNNModel
from rsl_rl.utils import split_and_pad_trajectories
from tensordict import TensorDict
from test_ppo import _algorithm, _assert_same_state, _rollout, _rollout_and_update, _through_bytes, host_reads

from warpadv.learning.ppo import FastPPO, unrollable, unrolled_latent


def recurrent(rnn_type: str, layers: int = 1, models: tuple[str, ...] = ("actor", "critic")):
    """A cfg change: these models become rsl-rl RNNModels."""
    def alter(cfg: dict) -> None:
        for model in models:
            cfg[model].update(class_name="RNNModel", rnn_type=rnn_type, rnn_hidden_dim=8, rnn_num_layers=layers)
    return alter


@pytest.mark.parametrize("rnn_type, layers", [("gru", 1), ("gru", 2), ("lstm", 1), ("lstm", 2)])
def test_the_unrolled_rnn_gives_rsl_rls_latents_over_split_trajectories(rnn_type: str, layers: int) -> None:
    """rsl-rl's path: split at dones, pad, run torch's RNN from the states saved where trajectories start, unpad.
    The saved states of other steps are noise here: neither may read them."""
    g = torch.Generator().manual_seed(0)
    steps, envs = 6, 5
    obs = TensorDict({"policy": torch.randn(steps, envs, 4, generator=g)}, batch_size=[steps, envs])
    torch.manual_seed(0)
    model = RNNModel(obs[0], {"actor": ["policy"]}, "actor", 3, hidden_dims=[8], obs_normalization=True,
                     rnn_type=rnn_type, rnn_hidden_dim=7, rnn_num_layers=layers)
    model.obs_normalizer.update(torch.randn(20, 4, generator=g) * 3 + 1)  # a normalizer that moves its input
    dones = (torch.rand(steps, envs, 1, generator=g) < 0.3).to(torch.uint8)
    dones[2, 0] = dones[0, 1] = 1  # trajectories of one step and of several, in one env
    saved = [torch.randn(steps, layers, envs, 7, generator=g) for _ in range(1 if rnn_type == "gru" else 2)]
    padded, masks = split_and_pad_trajectories(obs, dones)
    starts = torch.cat([torch.ones_like(dones[:1]), dones[:-1]]).bool()
    at_starts = [s.permute(2, 0, 1, 3)[starts[..., 0].T].transpose(1, 0).contiguous() for s in saved]
    expected = model.get_latent(padded, masks, at_starts[0] if rnn_type == "gru" else tuple(at_starts))
    latent = unrolled_latent(model, obs, starts, [s.transpose(1, 2) for s in saved])
    assert latent.shape == expected.shape == (steps, envs, 7)
    torch.testing.assert_close(latent, expected, rtol=1e-5, atol=1e-6)


class OwnLatent(RNNModel):
    def get_latent(self, obs, masks=None, hidden_state=None):
        return super().get_latent(obs, masks, hidden_state) * 2.0


def test_a_recurrent_model_the_unroll_does_not_cover_keeps_rsl_rls_update() -> None:
    """Another latent (a subclass's own get_latent) or an RNN rsl-rl does not build (dropout, both directions): the
    unrolled GRU would train another model, so FastPPO refuses its update for these, as rsl-rl's stays right."""
    obs = TensorDict({"policy": torch.zeros(3, 4)}, batch_size=[3])
    def model(cls=RNNModel, **rnn):
        m = cls(obs, {"actor": ["policy"]}, "actor", 2, hidden_dims=[8], rnn_type="gru", rnn_hidden_dim=5)
        if rnn:
            m.rnn.rnn = torch.nn.GRU(4, 5, **rnn)
        return m
    assert unrollable(model()) and unrollable(model(num_layers=2))
    assert not unrollable(model(OwnLatent))
    assert not unrollable(model(num_layers=2, dropout=0.5)) and not unrollable(model(bidirectional=True))
    assert unrollable(torch.nn.Linear(2, 2))  # not recurrent: the feedforward update's


def _recurrent_pair(alter, rnd: bool = False, done_rate: float = 0.2):
    """FastPPO and rsl-rl's PPO from the same weights, each after one seeded rollout and update."""
    fast, stock = _algorithm("PPO", rnd=rnd, alter=alter), _algorithm("PPO", fast_update=False, rnd=rnd, alter=alter)
    assert type(fast) is FastPPO and fast.fast_update and fast.recurrent and not hasattr(stock, "fast_update")
    results = []
    for alg in (fast, stock):
        _rollout(alg, done_rate=done_rate)
        assert done_rate == 0 or alg.storage.dones.any()
        results.append(alg.update())
    return fast, results[0], stock, results[1]


@pytest.mark.parametrize("case", ["gru", "gru 2 layers", "lstm", "lstm critic only", "gru actor only"])
def test_the_recurrent_fast_update_matches_rsl_rls_recurrent_update(case: str) -> None:
    alter = {"gru": recurrent("gru"), "gru 2 layers": recurrent("gru", 2), "lstm": recurrent("lstm"),
             "lstm critic only": recurrent("lstm", models=("critic",)),
             "gru actor only": recurrent("gru", models=("actor",))}[case]
    fast, fast_losses, stock, stock_losses = _recurrent_pair(alter)
    _assert_same_state(fast, stock)
    assert fast_losses.keys() == stock_losses.keys() == {"value", "surrogate", "entropy"}
    for k in stock_losses:
        assert fast_losses[k] == pytest.approx(stock_losses[k], rel=1e-5, abs=1e-7)


def test_rnd_learns_on_the_rollouts_steps_where_rsl_rl_also_counts_the_padding() -> None:
    """With no episode ending in the rollout there is no padding, and RND's update is rsl-rl's too; where
    trajectories split, actor and critic still match rsl-rl's, and RND's predictor (trained on zero padding
    there) does not."""
    fast, fast_losses, stock, stock_losses = _recurrent_pair(recurrent("gru"), rnd=True, done_rate=0.0)
    _assert_same_state(fast, stock)
    assert fast_losses["rnd"] == pytest.approx(stock_losses["rnd"], rel=1e-5)
    fast, fast_losses, stock, stock_losses = _recurrent_pair(recurrent("gru"), rnd=True)
    _assert_same_state(fast, stock, with_rnd=False)
    assert fast_losses["rnd"] != pytest.approx(stock_losses["rnd"], rel=1e-3)
    predictors = [torch.cat([p.flatten() for p in alg.rnd.predictor.parameters()]) for alg in (fast, stock)]
    assert not torch.allclose(*predictors, rtol=1e-4, atol=1e-6)


def test_the_recurrent_update_reads_the_host_once_per_update_not_per_minibatch(monkeypatch) -> None:
    assert host_reads(monkeypatch, 1, recurrent("gru")) == host_reads(monkeypatch, 4, recurrent("gru"))


def test_a_recurrent_run_resumes_as_the_uninterrupted_run() -> None:
    """A resume starts its RNNs from zeros, as the uninterrupted run does here after one update."""
    straight, resumed = (_algorithm("PPO", rnd=True, alter=recurrent("lstm")) for _ in range(2))
    _rollout_and_update(straight)
    resumed.load(_through_bytes(straight.save()), None, strict=True)
    for model in (straight.actor, straight.critic):
        model.reset()
    assert _rollout_and_update(straight) == _rollout_and_update(resumed)
    _assert_same_state(straight, resumed, exact=True)


def _models(alg, with_rnd: bool) -> list[torch.nn.Module]:
    return [alg.actor, alg.critic, *([alg.rnd] if with_rnd else [])]


def _assert_same_updates(left, right, start: list[dict], with_rnd: bool, rel: float = 5e-3) -> None:
    """Each model's weight change from `start` and its Adam moments, as whole tensors, within `rel` of each other.
    On a GPU the same update in other kernels (cuDNN's GRU, the unroll's) differs in rounding, and Adam's step of
    about lr whatever a gradient's size turns a near-zero gradient's flipped sign into a weight difference of about
    lr: an element-wise rtol of 1e-5 fails on it (H100, 2026-12-25). On the cpu the fast update is 2e-7 (MLP) and
    2e-4 (GRU: RND's padding) apart from rsl-rl's, gradient noise of 1e-4 relative about 1e-3, and a doubled entropy
    coefficient 0.02, a learning rate 10% higher 0.04–0.3."""
    def gap(a: torch.Tensor, b: torch.Tensor) -> float:
        return float((a.double() - b.double()).norm() / b.double().norm().clamp_min(1e-30))
    gaps = {}
    for a, b, before in zip(_models(left, with_rnd), _models(right, with_rnd), start):
        for k, x in a.state_dict().items():
            y, x0 = b.state_dict()[k], before[k]
            if not x.is_floating_point() or torch.equal(y, x0):
                assert torch.equal(x, y), k
            else:
                gaps[f"{type(a).__name__} {k}"] = gap(x - x0, y - x0)
    optimizers = [(left.optimizer, right.optimizer)] + ([(left.rnd.optimizer, right.rnd.optimizer)] if with_rnd else [])
    for o_a, o_b in optimizers:
        for p_a, p_b in zip(*(chain(*(g["params"] for g in o.param_groups)) for o in (o_a, o_b))):
            s_a, s_b = o_a.state[p_a], o_b.state[p_b]
            assert float(s_a["step"]) == float(s_b["step"]) > 0
            for moment in ("exp_avg", "exp_avg_sq"):
                gaps[f"Adam's {moment} of a {tuple(p_a.shape)} parameter"] = gap(s_a[moment], s_b[moment])
    worst = max(gaps, key=gaps.get)
    print(f"largest gap to rsl-rl's update: {gaps[worst]:.1e} of its size ({worst})")  # gpu_session.sh's log
    assert gaps[worst] < rel, f"{worst}: {gaps[worst]:.1e} of its size apart"
    assert left.learning_rate == right.learning_rate


@pytest.mark.skipif(not torch.cuda.is_available(), reason="the CUDA graph needs a GPU")
@pytest.mark.parametrize("memory", ["feedforward", "gru"])
def test_cuda_graph_update_matches_eager_and_rsl_rl(memory: str) -> None:
    """Three eager minibatches, then the captured graph; twice, so the second update only replays. The second
    update of both fast variants runs with any host sync an error: all of it stays on the device. RND is rsl-rl's
    where no trajectory is padded: feedforward. A recurrent model's update without the graph is rsl-rl's on cuda."""
    alter = recurrent("gru") if memory == "gru" else None
    graph, eager, stock = (_algorithm("PPO", fast_update=fast, rnd=True, device="cuda", cuda_graph=captured,
                                      alter=alter) for fast, captured in ((True, True), (True, False), (False, False)))
    assert graph.use_cuda_graph and eager.fast_update == (alter is None)
    assert not (eager.fast_update and eager.use_cuda_graph)
    with_rnd = alter is None  # rsl-rl's recurrent RND loss counts the padding (finding 58)
    start = [{k: v.clone() for k, v in m.state_dict().items()} for m in _models(stock, with_rnd=True)]
    for second in (False, True):
        for alg in (graph, eager, stock):
            _rollout(alg)
            torch.manual_seed(2)  # the minibatch permutation
            if second and getattr(alg, "fast_update", False):
                torch.cuda.synchronize()
                torch.cuda.set_sync_debug_mode("error")
                try:
                    means = alg.update_on_device()
                finally:
                    torch.cuda.set_sync_debug_mode("default")
                alg.learning_rate = float(means[-1])
            else:
                alg.update()
        assert graph._graph is not None
        _assert_same_updates(graph, stock, start, with_rnd)
        if eager.fast_update:  # the same kernels, eager: within float rounding, element by element
            _assert_same_state(graph, eager)
        else:  # FastPPO kept rsl-rl's update: the same one
            _assert_same_updates(eager, stock, start, with_rnd=True)
