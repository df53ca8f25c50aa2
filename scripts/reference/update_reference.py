"""The RL updates of MAQ's released code (rlglab/maq), written in PyTorch from a
reading of it, for the update parity test (`learner/tests/update_parity.rs`).

- rlpd / sac: `RLPD_MAQ/RLPDMAQ.py`, `MAQDRLPDSACAgent.update` (and the same body
  in `RLPD_MAQ/base_agent.py`, `DiscreteSACAgent.update`, for MAQ's SAC): two
  critics, each with its own Adam, regressed onto
  r + gamma (1 - d) sum_a' pi(a'|s') [min Q_old(s', a') - alpha log(pi(a'|s') + 1e-8)];
  then the actor, against the updated critics' minimum,
  mean sum_a pi(a|s) [alpha log(pi(a|s) + 1e-8) - min Q(s, a)];
  then, every `target_update_every` updates, Polyak averaging of the old critics.
- iql: `IQL/iql_MAQ_trainer.py`, `MAQImplicitQLearning._update`: one module holding
  Q1, Q2 (on the code one-hot beside the state), V and the policy; one loss
  V_expectile + (mse(Q1, y) + mse(Q2, y)) / 2 + AWR + 0.5 KL(prior || policy)
  from the same parameters (y = r + gamma (1 - d) V(s') without gradient), one
  Adam, one clip of the global gradient norm, then Polyak averaging.

Usage: python update_reference.py DIR. DIR holds `config.json` (the algorithm and
its hyperparameters), `init.npz` (the networks, named as HiMAQ's checkpoints name
them) and `batch0.npz`, `batch1.npz`, ... (states, codes, rewards, next_states,
terminals). Writes `reference.npz`: every network after the updates under the same
names, |gradient| of the last update of each trained network under
`grad_abs.<name>`, and per update i `loss{i}.critic`, `loss{i}.actor` (rlpd/sac)
or `loss{i}.total` (iql).
"""
import json
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

directory = sys.argv[1]
cfg = json.load(open(os.path.join(directory, "config.json")))
torch.set_num_threads(1)
init = dict(np.load(os.path.join(directory, "init.npz")))


def mlp(state, prefix, input_dim, hidden, output):
    """MAQ's MLP (Linear, ReLU, Linear, ReLU, Linear) with the weights under `prefix`."""
    net = nn.Sequential(
        nn.Linear(input_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, output)
    )
    with torch.no_grad():
        for i in (0, 2, 4):
            net[i].weight.copy_(torch.from_numpy(state[f"{prefix}.{i}.weight"]))
            net[i].bias.copy_(torch.from_numpy(state[f"{prefix}.{i}.bias"]))
    return net


def export(net, prefix, out):
    """The weights, and |gradient| of the last update under `grad_abs.` (none for
    target networks): where a gradient cancels to nearly nothing, float32
    round-off decides Adam's step, and the parity test must know where."""
    for i in (0, 2, 4):
        for kind, p in (("weight", net[i].weight), ("bias", net[i].bias)):
            out[f"{prefix}.{i}.{kind}"] = p.detach().numpy()
            if p.grad is not None:
                out[f"grad_abs.{prefix}.{i}.{kind}"] = p.grad.abs().numpy()


def batches():
    i = 0
    while os.path.exists(os.path.join(directory, f"batch{i}.npz")):
        b = dict(np.load(os.path.join(directory, f"batch{i}.npz")))
        yield i, {k: torch.from_numpy(v) for k, v in b.items()}
        i += 1


def soft_update(target, source, tau):
    for t, s in zip(target.parameters(), source.parameters()):
        t.data.copy_((1 - tau) * t.data + tau * s.data)


def discrete_sac():
    obs, codes, hidden = cfg["obs_dim"], cfg["codes"], cfg["hidden"]
    actor = mlp(init, "actor", obs, hidden, codes)
    critic1 = mlp(init, "critics.q0", obs, hidden, codes)
    critic2 = mlp(init, "critics.q1", obs, hidden, codes)
    critic1_old = mlp(init, "target_critics.q0", obs, hidden, codes)
    critic2_old = mlp(init, "target_critics.q1", obs, hidden, codes)
    actor_optim = torch.optim.Adam(actor.parameters(), lr=cfg["actor_lr"])
    critic1_optim = torch.optim.Adam(critic1.parameters(), lr=cfg["critic_lr"])
    critic2_optim = torch.optim.Adam(critic2.parameters(), lr=cfg["critic_lr"])
    alpha, gamma, tau = cfg["alpha"], cfg["gamma"], cfg["tau"]
    out, updates = {}, 0
    for i, b in batches():
        state, next_state = b["states"], b["next_states"]
        action = b["codes"].long().unsqueeze(1)
        reward, done = b["rewards"].unsqueeze(1), b["terminals"].unsqueeze(1)
        with torch.no_grad():
            next_probs = F.softmax(actor(next_state), dim=1)
            min_q_next = torch.min(critic1_old(next_state), critic2_old(next_state))
            target_v = (next_probs * (min_q_next - alpha * torch.log(next_probs + 1e-8))).sum(dim=1, keepdim=True)
            q_target = reward + gamma * target_v * (1 - done)
        critic1_loss = F.mse_loss(critic1(state).gather(1, action), q_target)
        critic2_loss = F.mse_loss(critic2(state).gather(1, action), q_target)
        critic1_optim.zero_grad()
        critic1_loss.backward()
        critic1_optim.step()
        critic2_optim.zero_grad()
        critic2_loss.backward()
        critic2_optim.step()
        probs = F.softmax(actor(state), dim=1)
        log_probs = torch.log(probs + 1e-8)
        with torch.no_grad():
            min_q = torch.min(critic1(state), critic2(state))
        actor_loss = (probs * (alpha * log_probs - min_q)).sum(dim=1).mean()
        actor_optim.zero_grad()
        actor_loss.backward()
        actor_optim.step()
        updates += 1
        if updates % cfg["target_update_every"] == 0:
            soft_update(critic1_old, critic1, tau)
            soft_update(critic2_old, critic2, tau)
        out[f"loss{i}.critic"] = np.float64(critic1_loss.item() + critic2_loss.item())
        out[f"loss{i}.actor"] = np.float64(actor_loss.item())
    export(actor, "actor", out)
    export(critic1, "critics.q0", out)
    export(critic2, "critics.q1", out)
    export(critic1_old, "target_critics.q0", out)
    export(critic2_old, "target_critics.q1", out)
    return out


class PolicyValueFunction(nn.Module):
    def __init__(self, obs, codes, hidden, state):
        super().__init__()
        self.codes = codes
        self.qf1 = mlp(state, "critics.q0", obs + codes, hidden, 1)
        self.qf2 = mlp(state, "critics.q1", obs + codes, hidden, 1)
        self.vf = mlp(state, "value.v", obs, hidden, 1)
        self.policy = mlp(state, "actor", obs, hidden, codes)

    def forward(self, state, action=None):
        q1 = q2 = None
        if action is not None:
            x = torch.cat([state, F.one_hot(action.long(), num_classes=self.codes).float()], 1)
            q1, q2 = self.qf1(x).squeeze(1), self.qf2(x).squeeze(1)
        return self.policy(state), self.vf(state).squeeze(1), q1, q2


def iql():
    obs, codes, hidden = cfg["obs_dim"], cfg["codes"], cfg["hidden"]
    net = PolicyValueFunction(obs, codes, hidden, init)
    target_state = dict(init)
    for k in list(init):
        if k.startswith("target_critics."):
            target_state["critics." + k[len("target_critics."):]] = init[k]
    q_target = PolicyValueFunction(obs, codes, hidden, target_state).requires_grad_(False)
    prior = mlp(init, "prior.prior", obs, hidden, codes)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg["lr"])
    out = {}
    for i, b in batches():
        states, actions, next_states = b["states"], b["codes"].long(), b["next_states"]
        rewards, terminals = b["rewards"], b["terminals"]
        with torch.no_grad():
            _, _, q1, q2 = q_target(states, actions)
            target_q = torch.min(q1, q2)
        logits, v, q1_pred, q2_pred = net(states, actions)
        adv = target_q - v
        v_loss = torch.mean(torch.abs(cfg["expectile"] - (adv < 0).float()) * adv**2)
        with torch.no_grad():
            _, next_v, _, _ = net(next_states)
            next_q = rewards + (1.0 - terminals) * cfg["gamma"] * next_v
        q_loss = (F.mse_loss(q1_pred, next_q) + F.mse_loss(q2_pred, next_q)) / 2
        exp_adv = torch.exp(cfg["temperature"] * adv.detach()).clamp(max=cfg["max_weight"])
        log_probs = torch.distributions.Categorical(logits=logits).log_prob(actions)
        actor_loss = torch.mean(-log_probs * exp_adv)
        kl = nn.KLDivLoss(reduction="batchmean", log_target=True)(
            F.log_softmax(logits, dim=1), F.log_softmax(prior(states).detach(), dim=1)
        )
        loss = v_loss + q_loss + actor_loss + cfg["kl_coefficient"] * kl
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), max_norm=cfg["gradient_clip"])
        optimizer.step()
        soft_update(q_target, net, cfg["tau"])
        out[f"loss{i}.total"] = np.float64(loss.item())
    export(net.policy, "actor", out)
    export(net.qf1, "critics.q0", out)
    export(net.qf2, "critics.q1", out)
    export(net.vf, "value.v", out)
    export(q_target.qf1, "target_critics.q0", out)
    export(q_target.qf2, "target_critics.q1", out)
    return out


result = iql() if cfg["algo"] == "iql" else discrete_sac()
np.savez(os.path.join(directory, "reference.npz"), **result)
print(json.dumps({"written": os.path.join(directory, "reference.npz")}))
