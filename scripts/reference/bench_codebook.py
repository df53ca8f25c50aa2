"""Seconds per training epoch of the HiMAQ / MAQ macro-action VQ-VAE in PyTorch,
the reference for `himaq bench codebook`: the same networks, losses, stop-gradients,
batching (index_select over a shuffled order), Adam and per-batch code usage as
HiMAQ's Rust trainer, on random windows of the given count.

Arguments (JSON on argv[1]): windows, obs_dim, act_dim, horizon, k, alpha, levels,
latent, hidden, batch, epochs, threads, float64, seed. Prints JSON {"seconds_per_epoch": ...}.
"""
import json
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

p = json.loads(sys.argv[1])
torch.set_num_threads(p["threads"])
torch.manual_seed(p["seed"])
dtype = torch.float64 if p["float64"] else torch.float32
H, obs, act, latent, hidden = p["horizon"], p["obs_dim"], p["act_dim"], p["latent"], p["hidden"]
level1_codes = p["alpha"] * p["k"] if p["levels"] == 2 else p["k"]


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, o))


class VqVae(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = mlp(obs + H * act, latent)
        self.decoder = mlp(obs + latent, H * act)
        self.level1 = nn.Parameter(torch.randn(level1_codes, latent))
        self.level2 = nn.Parameter(torch.randn(p["k"], latent)) if p["levels"] == 2 else None


def nearest(x, c):
    d = x.pow(2).sum(1, keepdim=True) - 2.0 * x @ c.T + c.pow(2).sum(1)[None]
    return d.argmin(1)


model = VqVae().to(dtype)
opt = torch.optim.Adam(model.parameters(), lr=3e-4)
n = p["windows"]
states = torch.randn(n, obs, dtype=dtype)
macros = torch.randn(n, H * act, dtype=dtype)
usage1 = [0] * level1_codes
usage2 = [0] * p["k"]


def epoch():
    order = torch.randperm(n)
    for start in range(0, n, p["batch"]):
        idx = order[start:start + p["batch"]]
        s, m = states.index_select(0, idx), macros.index_select(0, idx)
        e = model.encoder(torch.cat([s, m], 1))
        i1 = nearest(e.detach(), model.level1.detach())
        q1 = model.level1.index_select(0, i1)
        q1_st = e + (q1 - e).detach()
        commit = F.mse_loss(e, q1.detach())
        codebook = F.mse_loss(e.detach(), q1)
        latent_in = q1_st
        if model.level2 is not None:
            i2 = nearest(q1.detach(), model.level2.detach())
            q2 = model.level2.index_select(0, i2)
            latent_in = q1_st + (q2 - q1_st).detach()
            commit = commit + F.mse_loss(q1, q2.detach())
            codebook = codebook + F.mse_loss(q1.detach(), q2)
        recon = F.mse_loss(model.decoder(torch.cat([s, latent_in], 1)), m)
        loss = recon + 0.25 * commit + 1.0 * codebook
        opt.zero_grad()
        loss.backward()
        opt.step()
        loss.item()
        for j, c in enumerate(torch.bincount(i1, minlength=level1_codes).tolist()):
            usage1[j] += c
        if model.level2 is not None:
            for j, c in enumerate(torch.bincount(i2, minlength=p["k"]).tolist()):
                usage2[j] += c


epoch()  # warm-up
start = time.perf_counter()
for _ in range(p["epochs"]):
    epoch()
print(json.dumps({"seconds_per_epoch": (time.perf_counter() - start) / p["epochs"]}))
