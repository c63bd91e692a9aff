"""rsl-rl-lib's PPO with an update that never waits for the GPU, and CaTPPO (δ-aware returns) on top.

FastPPO runs rsl-rl's update rule, minibatch for minibatch, without its host syncs: the losses add up
on the device and are read once per update, together with the learning rate. The adaptive-KL rule
(rsl-rl's: /1.5 above 2 desired_kl, x1.5 below desired_kl / 2, within [1e-5, 1e-2]) moves a float64
device tensor, and a float32 copy of it is the lr of a fused Adam (capturable on cuda). On cuda the
minibatch step (forward, backward, gradient clipping, both optimizer steps) is one CUDA graph that
reads static buffers, which each minibatch's indices gather into; it holds PPO's settings as constants,
so a setting changed between updates has it captured anew. rsl-rl's observation normalizers and RNNs
get twins with the same arithmetic and no host sync (every step, in the rollout too). A recurrent actor or
critic trains on rsl-rl's recurrent minibatches (one slice of envs each, the same in every epoch, whole rollout
columns), its RNN unrolled a step at a time from the saved hidden states where trajectories start: rsl-rl splits
and pads the trajectories instead, shapes only the host can know, for the same latents. The one difference: RND's
loss is over the rollout's steps, where rsl-rl's recurrent update counts the padding too. Checkpoints keep
rsl-rl's format. Where the fast update or the graph cannot run, FastPPO says so in one line, at construction.

CaTPPO: rsl-rl-lib's RolloutStorage keeps dones as bytes, so a fractional termination probability
passed as `dones` would silently become 0. CaTPPO carries it in float, beside the storage, and
discounts with it: delta_t = r_t + gamma (1 - d_t)(1 - done_t) V_{t+1} - V_t and
A_t = delta_t + gamma lambda (1 - d_t)(1 - done_t) A_{t+1} (the paper's Eq. 5 in GAE form).
"""

from __future__ import annotations

from itertools import chain

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel, RNNModel
from rsl_rl.modules import RNN, EmpiricalNormalization
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict
# No warpadv imports: benchmarks/ppo_update_bench.py loads this file alone, where no Warp is installed.

LR_MIN, LR_MAX = 1e-5, 1e-2  # rsl-rl's clamps of the adaptive learning rate
GRAPH_WARMUP_STEPS = 3  # eager minibatches (cuBLAS, autograd, optimizer state) before the graph is captured
# The settings a captured minibatch step holds as constants (the learning rate is a device tensor it reads), and
# the minibatch count, which sizes the buffers it reads.
GRAPH_CONSTANTS = ("clip_param", "value_loss_coef", "entropy_coef", "max_grad_norm", "desired_kl", "schedule",
                   "use_clipped_value_loss", "normalize_advantage_per_mini_batch", "num_mini_batches")


def adapt_learning_rate(lr: torch.Tensor, kl_mean: torch.Tensor, desired_kl: float) -> torch.Tensor:
    """rsl-rl's adaptive-KL rule as tensor ops, so that no host sync decides the branch."""
    down = (lr / 1.5).clamp(min=LR_MIN)
    up = (lr * 1.5).clamp(max=LR_MAX)
    grow = (kl_mean < desired_kl / 2.0) & (kl_mean > 0.0)
    return torch.where(kl_mean > desired_kl * 2.0, down, torch.where(grow, up, lr))


def use_device_steps(optimizer: torch.optim.Optimizer, capturable: bool, lr: torch.Tensor | None = None) -> None:
    """Switch an Adam to fused steps whose counters live on the parameters' device; a tensor `lr` is
    then read on the device. `capturable` only where a CUDA graph captures it (torch warns otherwise)."""
    for group in optimizer.param_groups:
        group.update(fused=True, foreach=None, capturable=capturable)
        if lr is not None:
            group["lr"] = lr
    for param, state in optimizer.state.items():
        state["step"] = state["step"].to(device=param.device, dtype=torch.float32)


def allowed(asked: bool, refusal: str, obstacles: dict[str, bool]) -> bool:
    """Whether what was asked for runs: not where an obstacle holds, and then one line says so and why."""
    found = [why for why, holds in obstacles.items() if holds]
    if asked and found:
        print(f"FastPPO: {refusal}, since {' and '.join(found)}")
    return asked and not found


def stock_state_dict(optimizer: torch.optim.Optimizer, lr: float | None = None) -> dict:
    """The optimizer state as rsl-rl's own PPO writes it: a float lr (`lr`, else the group's), host
    step counts, unfused steps."""
    sd = optimizer.state_dict()  # its inner state dicts are the live ones: copy before changing
    return {"state": {k: {**s, "step": s["step"].to("cpu", torch.float32)} for k, s in sd["state"].items()},
            "param_groups": [{**g, "lr": float(g["lr"]) if lr is None else lr, "fused": None, "capturable": False}
                             for g in sd["param_groups"]]}


class FastPPO(PPO):
    """rsl-rl-lib's PPO; `fast_update=False` keeps its update and optimizer untouched."""

    def __init__(self, *args, fast_update: bool = True, cuda_graph: bool = False, tf32: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        without_host_syncs(*self._models())
        on_cuda = torch.device(self.device).type == "cuda"
        # rsl-rl's gradient all-reduce and autocast stay outside a graph; they run eager and sync-free.
        graph_obstacles = {"the device is not cuda": not on_cuda, "training is multi-GPU": self.is_multi_gpu,
                           "mixed precision is on": self.use_mixed_precision}
        self.recurrent = self.actor.is_recurrent or self.critic.is_recurrent
        no_graph = [why for why, holds in graph_obstacles.items() if holds] if cuda_graph else ["no --ppo.cuda-graph"]
        # The minibatch gather below has no symmetry augmentation, and steps a fused Adam. The unroll's small kernels
        # launched eager took 0.80 s an update on an H100 to rsl-rl's 0.46, captured 0.28 (FINDINGS 60).
        self.fast_update = allowed(fast_update, "rsl-rl-lib's own update", {
            "the optimizer is not Adam": not isinstance(self.optimizer, torch.optim.Adam),
            "symmetry is on": self.symmetry is not None,
            "a recurrent model is not one that unrolled_latent unrolls": not all(map(unrollable, self._models())),
            f"a recurrent model's unroll would run eager on cuda ({' and '.join(no_graph)})":
                self.recurrent and on_cuda and bool(no_graph)})
        if not self.fast_update:
            return
        if tf32 and on_cuda:
            torch.backends.cuda.matmul.fp32_precision = "tf32"  # process-wide: the rollout's matmuls too
        self.use_cuda_graph = allowed(cuda_graph, "no CUDA graph", graph_obstacles)
        self._lr = torch.tensor(self.learning_rate, dtype=torch.float64, device=self.device)
        self._optimizer_lr = self._lr.float()
        self._use_device_steps()
        self._batch: RolloutStorage.Batch | None = None
        self._batch_buffers: list[torch.Tensor] = []
        self._recurrent_buffers: list[torch.Tensor] = []  # where trajectories start, the actor's, the critic's states
        self._batch_shape: tuple | None = None  # the buffers' (leading shape, minibatch size)
        self._side_stream: torch.cuda.Stream | None = None
        self._reset_graph()

    def _models(self) -> tuple[nn.Module, ...]:
        """The learned models: actor, critic and, where on, RND."""
        return (self.actor, self.critic, *([self.rnd] if self.rnd else []))

    def _use_device_steps(self) -> None:
        use_device_steps(self.optimizer, self.use_cuda_graph, self._optimizer_lr)
        if self.rnd:
            use_device_steps(self.rnd.optimizer, self.use_cuda_graph)

    def _reset_graph(self) -> None:
        """Drop the graph: the next update captures one anew, with the constants of now."""
        self._graph: torch.cuda.CUDAGraph | None = None
        self._graph_losses: torch.Tensor | None = None
        self._graph_constants = self._constants()
        self._warmup_steps_left = GRAPH_WARMUP_STEPS

    def _constants(self) -> tuple:
        """The python values a captured minibatch step holds as constants: PPO's settings and the optimizer
        groups' (not the PPO lr: the graph reads that device tensor). Host values: comparing them never syncs."""
        optimizers = [self.optimizer] + ([self.rnd.optimizer] if self.rnd else [])
        groups = tuple((k, v) for o in optimizers for g in o.param_groups for k, v in g.items()
                       if k != "params" and not isinstance(v, torch.Tensor))
        return tuple(getattr(self, name) for name in GRAPH_CONSTANTS) + groups

    def _set_lr(self) -> None:
        """The float is the truth between updates (load, logging); the device rate follows it."""
        self._lr.fill_(self.learning_rate)
        self._optimizer_lr.copy_(self._lr)

    def update(self) -> dict[str, float]:
        if not self.fast_update:
            return super().update()
        *means, self.learning_rate = self.update_on_device().tolist()  # the update's one host sync
        names = ["value", "surrogate", "entropy"] + (["rnd"] if self.rnd else [])
        return dict(zip(names, means))

    def update_on_device(self) -> torch.Tensor:
        """The whole update with no host sync: [mean losses..., the new learning rate] as one float64 tensor."""
        st = self.storage
        self._set_lr()
        if self.use_cuda_graph and self._constants() != self._graph_constants:
            self._reset_graph()  # a setting the graph holds changed since its capture
        if self.recurrent:  # RolloutStorage.recurrent_mini_batch_generator's slices of envs, not shuffled
            mini_batch_size, dim = st.num_envs // self.num_mini_batches, 1
            indices = torch.arange(self.num_mini_batches * mini_batch_size, device=self.device)
            columns = self._rollout_columns() + self._recurrent_columns()
        else:  # the same draw as RolloutStorage.mini_batch_generator, so that a seed gives rsl-rl's minibatches
            mini_batch_size, dim = st.num_envs * st.num_transitions_per_env // self.num_mini_batches, 0
            indices = torch.randperm(self.num_mini_batches * mini_batch_size, requires_grad=False, device=self.device)
            columns = [c.flatten(0, 1) for c in self._rollout_columns()]
        loss_sums = None
        for _ in range(self.num_learning_epochs):
            for i in range(self.num_mini_batches):
                batch_idx = indices[i * mini_batch_size:(i + 1) * mini_batch_size]
                self._gather(columns, batch_idx, dim)
                losses = self._graphed_step() if self.use_cuda_graph else self._minibatch_step(self._batch)
                loss_sums = losses.clone() if loss_sums is None else loss_sums.add_(losses)
        obs = st.observations.flatten(0, 1)
        for model in self._models():
            model.update_normalization(obs)
        num_updates = self.num_learning_epochs * self.num_mini_batches
        st.clear()
        return torch.cat([loss_sums.double() / num_updates, self._lr.view(1)])

    def _rollout_columns(self) -> list[torch.Tensor]:
        """Every (steps, envs, ...) tensor a minibatch reads, observation groups first."""
        st = self.storage
        return [*(st.observations[k] for k in st.observations.keys()), st.actions, st.values, st.advantages,
                st.returns, st.actions_log_prob, *st.distribution_params]

    def _recurrent_columns(self) -> list[torch.Tensor]:
        """Where a trajectory starts (step 0, and after a done), then the saved hidden states (a GRU's one, an
        LSTM's two) of the actor and the critic, where recurrent: (steps, envs, ...) each."""
        st = self.storage
        dones = st.dones.bool()
        starts = torch.cat([torch.ones_like(dones[:1]), dones[:-1]])
        saved = chain(st.saved_hidden_state_a or [], st.saved_hidden_state_c or [])  # (steps, layers, envs, dim)
        return [starts, *(h.transpose(1, 2) for h in saved)]

    def _gather(self, columns: list[torch.Tensor], batch_idx: torch.Tensor, dim: int) -> None:
        """Copy the minibatch's rows (dim 0: transitions) or envs (dim 1: whole rollout columns) into static buffers
        (a captured graph reads fixed addresses)."""
        shape = (columns[0].shape[:dim], len(batch_idx))
        if self._batch is None or self._batch_shape != shape:  # new minibatch size (num_mini_batches): new buffers
            self._batch_shape = shape
            self._batch_buffers = [c.new_empty((*c.shape[:dim], len(batch_idx), *c.shape[dim + 1:])) for c in columns]
            keys = list(self.storage.observations.keys())
            obs, rest = self._batch_buffers[:len(keys)], self._batch_buffers[len(keys):]
            params = len(self.storage.distribution_params)
            self._batch = RolloutStorage.Batch(
                observations=TensorDict(dict(zip(keys, obs)), batch_size=obs[0].shape[:dim + 1]),
                actions=rest[0], values=rest[1], advantages=rest[2], returns=rest[3], old_actions_log_prob=rest[4],
                old_distribution_params=tuple(rest[5:5 + params]))
            self._recurrent_buffers = rest[5 + params:]
        for column, buffer in zip(columns, self._batch_buffers):
            torch.index_select(column, dim, batch_idx, out=buffer)

    def _latent(self, model: nn.Module, observations: TensorDict) -> torch.Tensor:
        """The model's latent of the minibatch; a recurrent model's over its slice of whole rollout columns."""
        if not model.is_recurrent:
            return model.get_latent(observations)
        starts, *states = self._recurrent_buffers
        actor_states = len(self.storage.saved_hidden_state_a or [])
        states = states[:actor_states] if model is self.actor else states[actor_states:]
        return unrolled_latent(model, observations, starts, states)

    def _graphed_step(self) -> torch.Tensor:
        """The minibatch step as one CUDA graph, captured after a few eager steps on real minibatches. A capture
        that fails leaves the run's updates eager, with the same losses: a training call is not lost to it."""
        if self._graph is None and self._warmup_steps_left > 0:
            self._warmup_steps_left -= 1
            return self._on_side_stream()
        if self._graph is None:
            try:
                self._capture()
            except RuntimeError as error:
                self._run_eager(error)
                return self._minibatch_step(self._batch)
        self._graph.replay()
        return self._graph_losses

    def _stream(self) -> torch.cuda.Stream:
        # One side stream for every warmup and the capture: autograd keeps each parameter's AccumulateGrad node,
        # with the stream it was made on, so a new stream per step made torch warn of a syncing stream mismatch.
        if self._side_stream is None:
            self._side_stream = torch.cuda.Stream(device=self.device)
        return self._side_stream

    def _on_side_stream(self) -> torch.Tensor:
        self._stream().wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(self._stream()):
            losses = self._minibatch_step(self._batch)
        torch.cuda.current_stream().wait_stream(self._stream())
        return losses

    def _capture(self) -> None:
        self.optimizer.zero_grad(set_to_none=True)  # the graph's backward allocates (and owns) the grads
        if self.rnd:
            self.rnd.optimizer.zero_grad(set_to_none=True)
        outer = torch.cuda.current_stream()  # the env's: Warp's physics and torch's ops stay ordered on it
        self._graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(self._graph, stream=self._stream()):
                self._graph_losses = self._minibatch_step(self._batch)
        finally:  # a capture that fails at its end raises before torch.cuda.graph restores the stream
            torch.cuda.set_stream(outer)

    def _run_eager(self, error: RuntimeError) -> None:
        """After a failed capture: nothing captured ran, so the optimizers' states are those of the last step."""
        cause = error.__context__ or error  # the capture's end fails with "a previous error": name that one
        first = (str(cause).strip().splitlines() or [""])[0]
        print(f"FastPPO: no CUDA graph from here, since its capture failed ({type(cause).__name__}: {first})"
              + ("; a recurrent model's unroll runs eager, slower than rsl-rl's update" if self.recurrent else ""))
        self.use_cuda_graph = False
        self._reset_graph()
        self._use_device_steps()  # not capturable: torch warns of capturable steps outside a graph

    def _minibatch_step(self, batch: RolloutStorage.Batch) -> torch.Tensor:
        """rsl-rl's minibatch update with no host sync; returns (value, surrogate, entropy[, rnd]) losses."""
        advantages = batch.advantages
        if self.normalize_advantage_per_mini_batch:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        with torch.amp.autocast(device_type=torch.device(self.device).type, enabled=self.use_mixed_precision,
                                dtype=torch.bfloat16):
            # rsl-rl's forward(stochastic_output=True) also samples actions the update never reads, and torch.normal's
            # check of the scale syncs (a CUDA graph cannot capture it): the distribution alone gives the losses, and
            # the sample's draws alone keep the random stream rsl-rl's.
            actor = self.actor
            actor.distribution.update(actor.mlp(self._latent(actor, batch.observations)))
            torch.randn_like(actor.distribution.mean)
            actions_log_prob = self.actor.get_output_log_prob(batch.actions)
            values = self.critic.mlp(self._latent(self.critic, batch.observations))  # rsl-rl's critic: no distribution
            entropy = self.actor.output_entropy.mean()
            if self.desired_kl is not None and self.schedule == "adaptive":
                self._adapt_learning_rate(batch.old_distribution_params, self.actor.output_distribution_params)
            ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))
            advantages = torch.squeeze(advantages)
            surrogate_loss = torch.max(-advantages * ratio, -advantages * torch.clamp(
                ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)).mean()
            if self.use_clipped_value_loss:
                value_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                value_loss = torch.max((values - batch.returns).pow(2), (value_clipped - batch.returns).pow(2)).mean()
            else:
                value_loss = (batch.returns - values).pow(2).mean()
            loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy
            rnd_loss = self.rnd.compute_loss(batch.observations) if self.rnd else None
        self.optimizer.zero_grad()
        loss.backward()
        if self.rnd:
            self.rnd.optimizer.zero_grad()
            rnd_loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        if self.rnd:
            self.rnd.optimizer.step()
        losses = [value_loss, surrogate_loss, entropy] + ([rnd_loss] if self.rnd else [])
        return torch.stack([x.detach().float() for x in losses])

    @torch.no_grad()
    def _adapt_learning_rate(self, old_params: tuple[torch.Tensor, ...], params: tuple[torch.Tensor, ...]) -> None:
        kl_mean = torch.mean(self.actor.get_kl_divergence(old_params, params))
        if self.is_multi_gpu:
            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
            kl_mean /= self.gpu_world_size
        self._lr.copy_(adapt_learning_rate(self._lr, kl_mean, self.desired_kl))
        if self.is_multi_gpu:  # rank 0's rate, as rsl-rl broadcasts it
            torch.distributed.broadcast(self._lr, src=0)
        self._optimizer_lr.copy_(self._lr)

    def save(self) -> dict:
        saved = super().save()
        if self.fast_update:
            # The float64 rate, not the optimizer's float32 copy: a resume continues rsl-rl's exact rule.
            saved["optimizer_state_dict"] = stock_state_dict(self.optimizer, self.learning_rate)
            if self.rnd:
                saved["rnd_optimizer_state_dict"] = stock_state_dict(self.rnd.optimizer)
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if self.fast_update:  # load_state_dict brought back rsl-rl's float lr and unfused, host-step Adam
            self.learning_rate = float(self.learning_rate)
            self._use_device_steps()
            self._set_lr()
            self._reset_graph()  # the optimizer's state tensors are new
        return load_iteration


class InPlaceNormalization(EmpiricalNormalization):
    """rsl-rl's running mean and variance, the same arithmetic with no host sync and in place: rsl-rl reads
    `count >= until` on the host and rebinds `_std`, where a captured graph would go on reading the old one."""

    @torch.jit.unused
    def update(self, x: torch.Tensor) -> None:
        if not self.training:
            return
        count_x = torch.full_like(self.count, x.shape[0])
        var_x = torch.var(x, dim=0, unbiased=False, keepdim=True)
        mean_x = torch.mean(x, dim=0, keepdim=True)
        if torch.distributed.is_initialized():  # rsl-rl's: the global mean, then the variances around it
            local_mean_x = mean_x
            torch.distributed.all_reduce(count_x)
            mean_sum_x = mean_x * x.shape[0]
            torch.distributed.all_reduce(mean_sum_x)
            mean_x = mean_sum_x / count_x
            var_sum_x = x.shape[0] * (var_x + (local_mean_x - mean_x).square())
            torch.distributed.all_reduce(var_sum_x)
            var_x = var_sum_x / count_x
        count = self.count + count_x
        rate = count_x / count
        delta_mean = mean_x - self._mean
        mean = self._mean + rate * delta_mean
        var = self._var + rate * (var_x - self._var + delta_mean * (mean_x - mean))
        if self.until is not None:  # past `until` the statistics stay, whatever the batch holds (a NaN too)
            learn = self.count < self.until
            count, mean, var = (torch.where(learn, new, old) for new, old in
                                ((count, self.count), (mean, self._mean), (var, self._var)))
        self.count.copy_(count)
        self._mean.copy_(mean)
        self._var.copy_(var)
        torch.sqrt(self._var, out=self._std)


def unrollable(model: nn.Module) -> bool:
    """Whether `unrolled_latent` computes the model's latent: a feedforward model, or rsl-rl's RNNModel itself (its
    get_latent) over a one-way GRU or LSTM without dropout or projection, as rsl-rl builds them."""
    if not getattr(model, "is_recurrent", False):
        return True
    rnn = getattr(getattr(model, "rnn", None), "rnn", None)
    return (type(model).get_latent is RNNModel.get_latent and isinstance(rnn, (nn.GRU, nn.LSTM))
            and not rnn.bidirectional and not rnn.dropout and not getattr(rnn, "proj_size", 0) and not rnn.batch_first)


def unrolled_latent(model: nn.Module, obs: TensorDict, starts: torch.Tensor, saved: list[torch.Tensor]) -> torch.Tensor:
    """An rsl-rl RNNModel's latent over (steps, envs) of a rollout, its GRU or LSTM unrolled a step at a time in
    torch's gate arithmetic: each step starts from the saved state where a trajectory starts (`starts`, (steps,
    envs, 1)), else from the step before's. `saved`: (steps, envs, layers, dim), a GRU's one, an LSTM's h and c."""
    x = MLPModel.get_latent(model, obs)  # the groups, concatenated and normalized
    rnn = model.rnn.rnn
    for layer in range(rnn.num_layers):
        w_ih, w_hh = getattr(rnn, f"weight_ih_l{layer}"), getattr(rnn, f"weight_hh_l{layer}")
        b_ih, b_hh = (getattr(rnn, f"bias_{k}_l{layer}") if rnn.bias else None for k in ("ih", "hh"))
        inputs = nn.functional.linear(x, w_ih, b_ih)  # every step's input gates in one matmul
        state, outputs = [s[0, :, layer] for s in saved], []
        for t in range(x.shape[0]):
            state = [torch.where(starts[t], s[t, :, layer], h) for s, h in zip(saved, state)]
            gates = nn.functional.linear(state[0], w_hh, b_hh)
            if isinstance(rnn, nn.LSTM):
                i, f, g, o = (inputs[t] + gates).chunk(4, -1)
                c = f.sigmoid() * state[1] + i.sigmoid() * g.tanh()
                state = [o.sigmoid() * c.tanh(), c]
            else:
                (r_x, z_x, n_x), (r_h, z_h, n_h) = inputs[t].chunk(3, -1), gates.chunk(3, -1)
                r, z = (r_x + r_h).sigmoid(), (z_x + z_h).sigmoid()
                n = (n_x + r * n_h).tanh()
                state = [(1.0 - z) * n + z * state[0]]
            outputs.append(state[0])
        x = torch.stack(outputs)
    return x


def zero_where_done(hidden: torch.Tensor | tuple[torch.Tensor, ...], dones: torch.Tensor):
    """A recurrent hidden state (a GRU's tensor or an LSTM's pair, layers x envs x features) zeroed in the envs
    that ended, by a mask: rsl-rl's boolean indexing asks the host for the count, a sync on cuda every step."""
    keep = (dones == 0).view(1, -1, 1)
    return (tuple(torch.where(keep, x, 0.0) for x in hidden) if isinstance(hidden, tuple)
            else torch.where(keep, hidden, 0.0))


class MaskedResetRNN(RNN):
    """rsl-rl's RNN, whose reset of the envs that ended zeroes them by a mask (rsl-rl's boolean indexing syncs on
    cuda, once per step and model)."""

    def reset(self, dones: torch.Tensor | None = None, hidden_state=None) -> None:
        if dones is None or hidden_state is not None or self.hidden_state is None:
            return super().reset(dones, hidden_state)
        self.hidden_state = zero_where_done(self.hidden_state, dones)


SYNC_FREE = {EmpiricalNormalization: InPlaceNormalization, RNN: MaskedResetRNN}


def without_host_syncs(*models: nn.Module) -> None:
    """Give rsl-rl's normalizers and RNNs in `models` their sync-free twins above (the state dicts are the same)."""
    for module in chain.from_iterable(m.modules() for m in models):
        module.__class__ = SYNC_FREE.get(type(module), type(module))


class CaTPPO(FastPPO):
    termination_prob: torch.Tensor | None = None

    def process_env_step(self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict) -> None:
        st = self.storage
        if self.termination_prob is None:
            self.termination_prob = torch.zeros(st.num_transitions_per_env, st.num_envs, 1, device=self.device)
        delta = extras["termination_prob"].view(-1).to(self.device)
        self.termination_prob[st.step] = delta.view(-1, 1)
        if "time_outs" in extras:  # rsl-rl's time-out bootstrap continues the return: it survives with (1 - delta)
            extras = {**extras, "time_outs": extras["time_outs"].to(self.device) * (1.0 - delta)}
        super().process_env_step(obs, rewards, dones, extras)

    def compute_returns(self, obs: TensorDict) -> None:
        st = self.storage
        critic_hidden_state = self.critic.get_hidden_state()
        last_values = self.critic(obs).detach()
        self.critic.reset(hidden_state=critic_hidden_state)
        st.returns, st.advantages = discounted_returns(
            st.rewards, st.values, st.dones.float(), self.termination_prob, last_values, self.gamma, self.lam)
        if not self.normalize_advantage_per_mini_batch:
            st.advantages = (st.advantages - st.advantages.mean()) / (st.advantages.std() + 1e-8)


def discounted_returns(rewards, values, dones, termination_prob, last_values, gamma: float, lam: float):
    """GAE with the survival discount (1 - termination_prob); all inputs are (T, N, 1)."""
    returns = torch.zeros_like(values)
    advantage = torch.zeros_like(last_values)
    for t in reversed(range(rewards.shape[0])):
        next_values = last_values if t == rewards.shape[0] - 1 else values[t + 1]
        keep = (1.0 - dones[t]) * (1.0 - termination_prob[t])
        delta = rewards[t] + gamma * keep * next_values - values[t]
        advantage = delta + gamma * lam * keep * advantage
        returns[t] = advantage + values[t]
    return returns, returns - values
