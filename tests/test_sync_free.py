"""rsl-rl's normalizer and RNN, and their sync-free twins of warpadv/learning/ppo.py: the same numbers."""

from __future__ import annotations

import pytest
import torch
from rsl_rl.modules import RNN, EmpiricalNormalization

from warpadv.learning.ppo import InPlaceNormalization, MaskedResetRNN, without_host_syncs


def test_in_place_normalizer_is_rsl_rls_and_stops_at_until() -> None:
    """Bit for bit rsl-rl's running statistics, batch after batch, freezing once `until` samples were seen (three
    batches of 40 here: the third learns, the fourth does not), and `_std` keeps its storage throughout."""
    stock, ours = EmpiricalNormalization(5, until=100), EmpiricalNormalization(5, until=100)
    without_host_syncs(torch.nn.Sequential(ours))
    assert type(ours) is InPlaceNormalization and type(stock) is EmpiricalNormalization
    std = ours._std
    g = torch.Generator().manual_seed(3)
    for batch in range(4):
        x = torch.randn(40, 5, generator=g) * (batch + 1) + batch
        stock.update(x)
        ours.update(x)
        for name in ("_mean", "_var", "_std", "count"):
            torch.testing.assert_close(getattr(ours, name), getattr(stock, name), rtol=0, atol=0)
    assert ours.count == 120 and ours._std is std
    assert ours.state_dict().keys() == stock.state_dict().keys()


@pytest.mark.parametrize("kind", ["gru", "lstm"])
def test_masked_reset_rnn_zeroes_the_ended_envs_as_rsl_rl_does(kind: str) -> None:
    stock, ours = RNN(3, hidden_dim=4, num_layers=2, type=kind), RNN(3, hidden_dim=4, num_layers=2, type=kind)
    ours.load_state_dict(stock.state_dict())
    without_host_syncs(ours)
    assert type(ours) is MaskedResetRNN
    g = torch.Generator().manual_seed(4)
    for step in range(3):
        x, dones = torch.randn(6, 3, generator=g), (torch.rand(6, generator=g) < 0.5).float()
        for rnn in (stock, ours):
            rnn(x)
            rnn.reset(dones)
        states = [(s,) if kind == "gru" else s for s in (stock.hidden_state, ours.hidden_state)]
        for a, b in zip(*states):
            torch.testing.assert_close(b, a, rtol=0, atol=0)
            assert b[:, dones == 1].abs().sum() == 0 and b[:, dones == 0].abs().sum() > 0
    ours.reset()
    assert ours.hidden_state is None


def test_the_normalizer_stays_frozen_past_until_whatever_the_batch_holds() -> None:
    ours = EmpiricalNormalization(3, until=10)
    without_host_syncs(torch.nn.Sequential(ours))
    ours.update(torch.randn(12, 3))
    frozen = {name: getattr(ours, name).clone() for name in ("_mean", "_var", "_std", "count")}
    ours.update(torch.full((4, 3), float("nan")))
    for name, value in frozen.items():
        torch.testing.assert_close(getattr(ours, name), value, rtol=0, atol=0)
