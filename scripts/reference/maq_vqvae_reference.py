"""MAQ's VQ-VAE training written in PyTorch from a reading of MAQ's code
(`VQVAE/modules.py`, `VQVAE/vqvae_train.py`, `VQVAE/dataset.py`), on the same demo
split as a `himaq pretrain` run, to check HiMAQ's single-level codebooks against it.

MAQ's rules, as read: encoder Linear(obs + H*act -> 256), ReLU, Linear(256, 256),
ReLU, Linear(256, 256); decoder Linear(obs + 256 -> 256), ReLU, Linear(256, 256),
ReLU, Linear(256 -> H*act); PyTorch's default initialisation; the codebook
U(-1/K, 1/K); float64; windows over the demos concatenated; Adam 3e-4, batch 32,
shuffled; loss = MSE(recon) + MSE(q, sg(e)) + 0.25 MSE(e, sg(q)); every 5 epochs
(after the epoch) usage is counted on the first window of each test batch (test
batches of 32, in order) and unused codes become copies of used ones drawn by
usage; every 20 epochs the learning rate is divided by n + 1; the last epoch's
model is the one used (its reinitialisation comes after it is saved).

Usage: python maq_vqvae_reference.py DEMOS.pickle SUMMARY.json H K EPOCHS SEED
(SUMMARY.json: a pretraining run's, for its train_episodes and test_episodes).
Prints JSON: the test split's reconstruction MSE (mean over windows and
entries) after the last epoch, and per level-1 code the test usage.
"""
import json
import pickle
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

demos_path, summary_path = sys.argv[1], sys.argv[2]
H, K, EPOCHS, SEED = (int(x) for x in sys.argv[3:7])
torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1)
demos = pickle.load(open(demos_path, "rb"))
summary = json.load(open(summary_path))


def windows(episodes):
    obs = np.concatenate([demos[e]["observations"] for e in episodes])
    act = np.concatenate([demos[e]["actions"] for e in episodes])
    n = len(obs) - H + 1
    states = torch.tensor(obs[:n], dtype=torch.float64)
    macros = torch.tensor(np.stack([act[i:i + H].reshape(-1) for i in range(n)]), dtype=torch.float64)
    return states, macros


train_s, train_m = windows(summary["train_episodes"])
test_s, test_m = windows(summary["test_episodes"])
obs_dim, macro_dim = train_s.shape[1], train_m.shape[1]


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, 256), nn.ReLU(True), nn.Linear(256, 256), nn.ReLU(True), nn.Linear(256, o))


class VQVAE(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = mlp(obs_dim + macro_dim, 256)
        self.codebook = nn.Embedding(K, 256)
        self.codebook.weight.data.uniform_(-1.0 / K, 1.0 / K)
        self.decoder = mlp(obs_dim + 256, macro_dim)

    def forward(self, s, m):
        e = self.encoder(torch.cat([s, m], 1))
        w = self.codebook.weight
        d = w.pow(2).sum(1)[None] + e.detach().pow(2).sum(1, keepdim=True) - 2 * e.detach() @ w.detach().T
        idx = d.argmin(1)
        q = w.index_select(0, idx)
        q_st = e + (q.detach() - e)  # straight-through to the encoder
        return self.decoder(torch.cat([s, q_st], 1)), e, q, idx


model = VQVAE().double()
opt = torch.optim.Adam(model.parameters(), lr=3e-4)
sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda epoch: 1 / (epoch + 1))
n = len(train_s)
for epoch in range(EPOCHS):
    model.train()
    for idx in torch.randperm(n).split(32):
        x, e, q, _ = model(train_s[idx], train_m[idx])
        loss = F.mse_loss(x, train_m[idx]) + F.mse_loss(q, e.detach()) + 0.25 * F.mse_loss(e, q.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    if (epoch + 1) % 5 == 0:
        if (epoch + 1) % 20 == 0:
            sched.step()
        with torch.no_grad():
            _, _, _, idx = model(test_s, test_m)
        if epoch + 1 < EPOCHS:  # MAQ's last checkpoint is saved before its reinit
            usage = torch.bincount(idx[::32], minlength=K).double()
            unused = (usage == 0).nonzero().squeeze(1)
            if len(unused) > 0 and usage.sum() > 0:
                with torch.no_grad():
                    src = torch.multinomial(usage, len(unused), replacement=True)
                    model.codebook.weight[unused] = model.codebook.weight[src]

with torch.no_grad():
    x, _, _, idx = model(test_s, test_m)
    mse = F.mse_loss(x, test_m).item()
print(json.dumps({"test_recon_mse": mse, "test_windows": len(test_s), "test_usage": torch.bincount(idx, minlength=K).tolist()}))
