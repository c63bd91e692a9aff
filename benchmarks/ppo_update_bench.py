"""Time rsl-rl-lib's PPO update against warpadv.learning.ppo.FastPPO's, per iteration, on a free fake env (no
physics: only torch and rsl-rl-lib are needed, so it runs on a bare GPU machine).

Sizes are warpadv's defaults: Stage I (235 actor / 259 critic obs, 12 actions) and Stage II (259
adversary obs, 226 actions, RND on the 72-dim rnd_state; stage2_gru: its --memory gru, a 256-unit GRU before
actor and critic), 24 steps, 5 epochs x 4 minibatches,
512-256-128 ELU, adaptive KL, obs normalization. Variants: rsl-rl's stock update, FastPPO eager and
CUDA-graph captured, each with and without TF32 (graph and TF32 are cuda only). Writes JSON lines
to stdout and the whole list to --out.

    python benchmarks/ppo_update_bench.py --device cuda --envs 4096 --out benchmarks/ppo_update_h100.json
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import sys
import time
from pathlib import Path

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict


def _load_fast_ppo():
    """warpadv/learning/ppo.py by path: importing the warpadv package would need Warp."""
    path = Path(__file__).parents[1] / "warpadv" / "learning" / "ppo.py"
    spec = importlib.util.spec_from_file_location("warpadv_ppo", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.FastPPO


FastPPO = _load_fast_ppo()

# Observation groups (name -> width), actor/critic groups, actions, RND state width.
STAGES = {
    "stage1": {"obs": {"policy": 235, "critic": 259}, "actor": ["policy"], "critic": ["critic"], "actions": 12,
               "rnd_state": None},
    "stage2": {"obs": {"adversary": 259, "rnd_state": 72}, "actor": ["adversary"], "critic": ["adversary"],
               "actions": 226, "rnd_state": 72},
}
STAGES["stage2_gru"] = {**STAGES["stage2"], "rnn": {"rnn_type": "gru", "rnn_hidden_dim": 256, "rnn_num_layers": 1}}
VARIANTS = ["stock", "stock_tf32", "fast_eager", "fast_eager_tf32", "fast_graph", "fast_graph_tf32"]
STEPS = 24


class FakeEnv(VecEnv):
    """Fresh random observations, rewards and a few dones each step; no physics."""

    def __init__(self, num_envs: int, device: str, obs: dict[str, int], actions: int):
        self.num_envs, self.num_actions, self.device = num_envs, actions, device
        self.max_episode_length = 1000
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.cfg = {}
        self.step_dt = 0.02
        self._obs = TensorDict({k: torch.randn(num_envs, n, device=device) for k, n in obs.items()},
                               batch_size=[num_envs])
        self._rew = torch.zeros(num_envs, device=device)
        self._done = torch.zeros(num_envs, device=device)

    @property
    def unwrapped(self):
        return self

    def get_observations(self):
        return self._obs

    def step(self, actions):
        for v in self._obs.values():
            v.normal_()
        self._rew.normal_()
        self._done.bernoulli_(0.002)
        return self._obs, self._rew, self._done, {"time_outs": torch.zeros_like(self._done)}


def train_cfg(stage: dict, algorithm: type, fast: dict) -> dict:
    mlp = {"class_name": "RNNModel" if "rnn" in stage else "MLPModel", "hidden_dims": [512, 256, 128],
           "activation": "elu", "obs_normalization": True, **stage.get("rnn", {})}
    rnd = None
    if stage["rnd_state"]:
        rnd = {"weight": 1.0, "learning_rate": 1e-3, "num_outputs": 64, "predictor_hidden_dims": [256, 128],
               "target_hidden_dims": [256, 128], "state_normalization": True}
    groups = {"actor": stage["actor"], "critic": stage["critic"], **({"rnd_state": ["rnd_state"]} if rnd else {})}
    return {
        "num_steps_per_env": STEPS, "save_interval": 10**9, "check_for_nan": False, "obs_groups": groups,
        "actor": {**mlp,
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0}},
        "critic": mlp,
        "algorithm": {"class_name": algorithm, "learning_rate": 1e-3, "num_learning_epochs": 5, "num_mini_batches": 4,
                      "clip_param": 0.2, "gamma": 0.99, "lam": 0.95, "entropy_coef": 0.01, "value_loss_coef": 1.0,
                      "max_grad_norm": 1.0, "desired_kl": 0.01, "schedule": "adaptive", "rnd_cfg": rnd, **fast},
    }


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def run(stage_name: str, variant: str, num_envs: int, iters: int, device: str) -> dict:
    stage, tf32 = STAGES[stage_name], variant.endswith("_tf32")
    if device.startswith("cuda"):
        torch.backends.cuda.matmul.fp32_precision = "tf32" if tf32 else "ieee"
    if variant.startswith("stock"):
        algorithm, fast = PPO, {}
    else:
        algorithm, fast = FastPPO, {"fast_update": True, "cuda_graph": "graph" in variant, "tf32": tf32}
    env = FakeEnv(num_envs, device, stage["obs"], stage["actions"])
    alg = OnPolicyRunner(env, train_cfg(stage, algorithm, fast), log_dir=None, device=device).alg
    obs = env.get_observations()
    collect, update = [], []
    for _ in range(iters + 1):  # the first iteration warms up (and captures the graph)
        sync(device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            for _ in range(STEPS):
                actions = alg.act(obs)
                obs, rew, dones, extras = env.step(actions)
                alg.process_env_step(obs, rew, dones, extras)
            alg.compute_returns(obs)
        sync(device)
        t1 = time.perf_counter()
        alg.update()
        sync(device)
        collect.append(t1 - t0)
        update.append(time.perf_counter() - t1)

    def median(x):
        return sorted(x)[len(x) // 2]

    c, u = median(collect[1:]), median(update[1:])
    return {"stage": stage_name, "variant": variant, "envs": num_envs, "steps": STEPS,
            "fast_update": bool(getattr(alg, "fast_update", False)),  # where FastPPO kept rsl-rl's update, False
            "graph_captured": bool(getattr(alg, "_graph", None)), "first_update_s": round(update[0], 4),
            "collect_s": round(c, 4), "update_s": round(u, 4),
            "steps_per_s_no_physics": round(num_envs * STEPS / (c + u))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--iters", type=int, default=6)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--stages", nargs="*", default=list(STAGES), choices=list(STAGES))
    ap.add_argument("--variants", nargs="*", default=VARIANTS, choices=VARIANTS)
    ap.add_argument("--threads", type=int, default=None, help="torch cpu threads")
    ap.add_argument("--out", default=None, help="JSON file for all rows")
    a = ap.parse_args()
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        sys.exit("--device cuda: no GPU is visible; use --device cpu")
    if a.threads:
        torch.set_num_threads(a.threads)
    on_cuda = a.device.startswith("cuda")
    variants = [v for v in a.variants if on_cuda or not (v.endswith("_tf32") or "graph" in v)]
    meta = {"device": torch.cuda.get_device_name(0) if on_cuda else f"cpu ({torch.get_num_threads()} threads)",
            "torch": torch.__version__, "rsl_rl_lib": importlib.metadata.version("rsl-rl-lib"),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    rows = []
    for stage in a.stages:
        for variant in variants:
            torch.manual_seed(0)
            row = {**meta, **run(stage, variant, a.envs, a.iters, a.device)}
            print(json.dumps(row), flush=True)
            rows.append(row)
    if a.out:
        Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
