"""An adversary with memory (issue 16): the history ring buffer on a scripted sequence, history and
GRU state that start over exactly where episodes end, a GRU adversary through train, resume and a
frozen finetune, one-line errors for a bad or mismatched --memory, and the memory rows of paper.py."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from rsl_rl.models import RNNModel
from tensordict import TensorDict

from warpadv.attacks.attack import Attack
from warpadv.attacks.envs import AttackEnv, FinetuneEnv, adversary_observation
from warpadv.attacks.envs import rnd_state
from warpadv.attacks.memory import ObservationHistory
from warpadv.attacks.spaces import AttackCfg
from warpadv.campaign import curves, experiments
from warpadv.errors import UserError
from warpadv.evaluation.metrics import attack_success
from warpadv.learning.train import train
from warpadv.policies.checkpoint import load_checkpoint
from warpadv.policies.frozen import load_frozen_policy
from warpadv.simulation.columns import PRIVILEGED_BLOCKS
from warpadv.simulation.env import Go2Env
from warpadv.tasks import AttackTask, FinetuneTask

from test_adversarial import quiet_cfg
from test_evaluate import _load_script
from test_experiments import SMOKE

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(device="cpu", num_envs=2, iterations=1, force_only=True)
BLOCKS = tuple(PRIVILEGED_BLOCKS)


def _small_ppo(task):
    task.ppo.num_steps_per_env, task.ppo.num_learning_epochs, task.ppo.num_mini_batches = 4, 1, 1
    return task


def _reference_past(episodes: list[list[torch.Tensor]], k: int) -> torch.Tensor:
    """Per env, the k-1 frames before the latest of its episode, most recent first, padded with its first."""
    rows = []
    for frames in episodes:
        past = [frames[max(len(frames) - 1 - i, 0)] for i in range(1, k)]
        rows.append(torch.cat(past))
    return torch.stack(rows)


def test_history_holds_exactly_the_last_k_frames_of_a_scripted_sequence() -> None:
    k, envs = 4, 3
    ends = {3: [1], 5: [0, 1], 6: [2]}  # step -> envs whose episode ends there (their frame is the first of the next)
    frame = lambda t: torch.tensor([[10.0 * t + e, -t] for e in range(envs)])  # noqa: E731
    history = ObservationHistory(frame(0), k)
    episodes = [[frame(0)[e]] for e in range(envs)]
    for t in range(1, 10):
        reset = torch.zeros(envs, dtype=torch.bool)
        reset[ends.get(t, [])] = True
        history.push(frame(t), reset)
        for e in range(envs):
            episodes[e] = [frame(t)[e]] if reset[e] else episodes[e] + [frame(t)[e]]
        torch.testing.assert_close(history.past(), _reference_past(episodes, k), rtol=0, atol=0)
    history.push(frame(10))  # None: every env starts over (a respawn of all)
    assert (history.past() == frame(10).repeat(1, k - 1)).all()


def test_history_past_builds_no_index_tensor_per_step(monkeypatch) -> None:
    history = ObservationHistory(torch.zeros(2, 3), 4)
    assert all(order.device == history.frames.device for order in history._orders)
    getitem = torch.Tensor.__getitem__

    def no_list_index(self, index):  # a list index is a new host tensor copied to the device: a sync on cuda
        assert not isinstance(index, list), "past() indexed its frames by a Python list"
        return getitem(self, index)

    monkeypatch.setattr(torch.Tensor, "__getitem__", no_list_index)
    for t in range(5):  # every ring position
        history.push(torch.full((2, 3), float(t + 1)))
        assert history.past().shape == (2, 9)


def _time_out_next_step(env: Go2Env, envs: list[int]) -> None:
    env.episode_length_buf[envs] = int(env.max_episode_length) - 1


def test_a_history_adversary_sees_the_last_k_observations_and_restarts_only_where_episodes_end() -> None:
    k = 3
    env = Go2Env(quiet_cfg(), num_envs=2, device="cpu", seed=1)
    attack = Attack(AttackCfg(command=False, observation=False), env, seed=0)
    adv = AttackEnv(env, attack, lambda obs: torch.zeros(2, 12), BLOCKS, 10.0, memory=f"history:{k}")
    episodes = [[f] for f in rnd_state(env, BLOCKS)]
    for t in range(6):
        if t == 3:
            _time_out_next_step(env, [0])
        obs, _, dones, _ = adv.step(torch.ones(2, 3))
        assert dones.tolist() == ([1.0, 0.0] if t == 3 else [0.0, 0.0])
        frames = rnd_state(env, BLOCKS)
        episodes = [[frames[e]] if dones[e] else episodes[e] + [frames[e]] for e in range(2)]
        expected = torch.cat([adversary_observation(env, BLOCKS), _reference_past(episodes, k)], dim=1)
        torch.testing.assert_close(obs["adversary"], expected, rtol=0, atol=0)
        if t == 3:  # env 0 starts over on its first frame; env 1 keeps its past
            assert (obs["adversary"][0, 259:] == frames[0].repeat(k - 1)).all()
            assert not (obs["adversary"][1, 259:] == frames[1].repeat(k - 1)).all()
    assert obs["adversary"].shape[1] == 259 + (k - 1) * 72 and obs["rnd_state"].shape[1] == 72


def test_a_frozen_gru_adversary_restarts_its_hidden_state_only_where_episodes_end() -> None:
    env = Go2Env(quiet_cfg(), num_envs=2, device="cpu", seed=1)
    attack = Attack(AttackCfg(command=False, observation=False), env, seed=0)
    obs = TensorDict({"adversary": adversary_observation(env, BLOCKS)}, batch_size=[2])
    gru = RNNModel(obs, {"actor": ["adversary"]}, "actor", attack.num_actions, hidden_dims=[16],
                   rnn_type="gru", rnn_hidden_dim=8).eval().requires_grad_(False)
    finetune = FinetuneEnv(env, attack, gru, BLOCKS)
    for _ in range(3):
        finetune.step(torch.zeros(2, 12))
    _time_out_next_step(env, [0])
    before = gru.rnn.hidden_state.clone()
    _, _, dones, _ = finetune.step(torch.zeros(2, 12))
    assert dones.tolist() == [1.0, 0.0] and (before[:, 0] != 0).any()
    x = gru.obs_normalizer(adversary_observation(env, BLOCKS)).unsqueeze(0)
    _, reset_in_0 = gru.rnn.rnn(x, torch.stack([torch.zeros_like(before[:, 0]), before[:, 1]], dim=1))
    _, kept = gru.rnn.rnn(x, before)
    torch.testing.assert_close(gru.rnn.hidden_state, reset_in_0)
    assert not torch.allclose(gru.rnn.hidden_state[:, 0], kept[:, 0])  # what carrying env 0's state would give


@pytest.fixture(scope="module")
def gru_runs(tmp_path_factory) -> dict[str, dict]:
    """A GRU adversary (force-only, RND on) trained 1 iteration, resumed for 1, then loaded frozen into a finetune."""
    root = tmp_path_factory.mktemp("gru")
    first = train(_small_ppo(AttackTask(**SMALL, memory="gru", log_dir=str(root / "attack"))))
    resumed = train(_small_ppo(AttackTask(**SMALL, memory="gru", resume=first["checkpoint"],
                                          log_dir=str(root / "resume"))))
    finetune = train(_small_ppo(FinetuneTask(**SMALL, memory="gru", adversary=resumed["checkpoint"],
                                             log_dir=str(root / "finetune"))))
    return {"first": first, "resumed": resumed, "finetune": finetune}


def test_a_gru_adversary_survives_save_resume_and_a_frozen_finetune(gru_runs: dict) -> None:
    first, resumed = (load_checkpoint(gru_runs[k]["checkpoint"], "--adversary") for k in ("first", "resumed"))
    assert first["infos"]["memory"] == resumed["infos"]["memory"] == "gru"
    assert "rnn.rnn.weight_hh_l0" in first["actor_state_dict"] and "rnn.rnn.weight_hh_l0" in first["critic_state_dict"]
    assert gru_runs["resumed"]["start_iteration"] == first["iter"] + 1 == resumed["iter"]
    assert not torch.equal(first["actor_state_dict"]["rnn.rnn.weight_hh_l0"],
                           resumed["actor_state_dict"]["rnn.rnn.weight_hh_l0"])  # the resumed run learned on
    obs = TensorDict({"adversary": torch.zeros(2, 259)}, batch_size=[2])
    frozen = load_frozen_policy(Path(gru_runs["resumed"]["checkpoint"]), obs, "adversary", 3, "adversary")
    assert isinstance(frozen, RNNModel) and frozen.is_recurrent
    for k, v in frozen.state_dict().items():
        torch.testing.assert_close(v, resumed["actor_state_dict"][k])
    assert gru_runs["finetune"]["task"] == "finetune" and gru_runs["finetune"]["iterations"] == 1
    evaluated = attack_success(ROOT / "assets" / "policies" / "locomotion.pt", gru_runs["resumed"]["checkpoint"],
                               num_envs=2, steps=3, attack=AttackCfg(command=False, observation=False))
    assert evaluated["steps"] == 3  # the evaluation rebuilt the GRU from its checkpoint (a 259-input MLP would not load)


def test_a_force_only_ablated_adversary_evaluates_as_its_checkpoint_records(tmp_path: Path) -> None:
    run = train(_small_ppo(AttackTask(**SMALL, air_time=False, log_dir=str(tmp_path))))
    meta = load_checkpoint(run["checkpoint"], "--adversary")["infos"]
    assert (meta["attack"]["force"], meta["attack"]["command"], meta["attack"]["observation"]) == (True, False, False)
    assert meta["privileged"] == [b for b in BLOCKS if b != "air_time"]
    # no attack or privileged override: AttackCfg() and every block would not fit its widths
    evaluated = attack_success(ROOT / "assets" / "policies" / "locomotion.pt", run["checkpoint"], num_envs=2, steps=3)
    assert evaluated["steps"] == 3


@pytest.mark.parametrize("flags, width", [
    (dict(memory="history:4"), 259 + 3 * 72),
    (dict(memory="history:4", shi=True), 235 + 3 * 48),  # Shi: no privileged blocks, no RND
    (dict(memory="history:3", air_time=False, contact_forces=False), 243 + 2 * 56),
    (dict(memory="gru", privileged=False), 235),
])
def test_every_memory_combines_with_the_privileged_ablations_and_shi(flags: dict, width: int) -> None:
    assert AttackTask(force_only=True, **flags).adversary_width() == width


def _history_checkpoint(tmp_path: Path, memory: str) -> str:
    data = torch.load(ROOT / "assets" / "policies" / "adversary.pt", map_location="cpu", weights_only=False)
    data["infos"] = {**(data.get("infos") or {}), "memory": memory}
    torch.save(data, tmp_path / "h.pt")
    return str(tmp_path / "h.pt")


MISMATCHES = {  # case: (the task, given tmp_path and the GRU checkpoint; what the one line says)
    "mlp adversary, --memory gru": (lambda d, g: FinetuneTask(memory="gru"), "trained with --memory none"),
    "gru adversary, --memory none": (lambda d, g: FinetuneTask(adversary=g, force_only=True), "--memory gru, but"),
    "history:4 adversary, history:8": (lambda d, g: FinetuneTask(adversary=_history_checkpoint(d, "history:4"),
                                                                 memory="history:8"), "pass --memory history:4"),
    "gru resume, --memory history:4": (lambda d, g: AttackTask(resume=g, force_only=True, memory="history:4"),
                                       "--resume checkpoint"),
}


@pytest.mark.parametrize("case", MISMATCHES)
def test_a_mismatched_memory_fails_in_one_line_before_the_env(case: str, tmp_path: Path, gru_runs: dict,
                                                              monkeypatch) -> None:
    for cls in (AttackTask, FinetuneTask):
        monkeypatch.setattr(cls, "make_env", lambda *a: pytest.fail("the env was built before the check"))
    make_task, message = MISMATCHES[case]
    task = make_task(tmp_path, gru_runs["resumed"]["checkpoint"])
    task.device, task.log_dir = "cpu", str(tmp_path / "log")
    with pytest.raises(UserError, match="--memory") as err:
        train(task)
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("value", ["lstm", "history:1", "history:x", "history:"])
def test_a_bad_memory_value_is_one_line(value: str, tmp_path: Path, capsys) -> None:
    with pytest.raises(UserError, match="pass --memory none, gru or history:K"):
        AttackTask(memory=value)
    assert _load_script("paper").main(["memory", "gru_full", "--root", str(tmp_path), "--memory", value]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --memory '{value}'") and "\n" not in err


def test_memory_rows_share_table4s_mlp_adversaries_and_run(tmp_path: Path) -> None:
    memory = experiments.TABLES["memory"]
    assert (memory["mlp_full"].adversary, memory["mlp_no_air_time"].adversary) == ("force_full", "force_no_air_time")
    for name, row in memory.items():
        args = experiments.stage_args("memory", name, "attack", tmp_path, ())
        assert "--force-only" in args and ("--no-air-time" in args) == name.endswith("no_air_time")
        assert ("--memory" in args) == (not name.startswith("mlp"))
    (summary,) = experiments.run("memory", "history_no_air_time", root=tmp_path, flags=SMOKE)
    k = int(experiments.MEMORY_HISTORY.split(":")[1])
    assert summary["obs_dims"]["adversary"] == 235 + 20 + (k - 1) * (48 + 20)  # no air time: 20 privileged columns
    dirs, labels = curves.fig2_dirs(tmp_path, "memory")
    assert labels == [memory["history_no_air_time"].label]
    assert curves.plot_fig2(dirs, tmp_path / "memory.png", labels=labels).is_file()
