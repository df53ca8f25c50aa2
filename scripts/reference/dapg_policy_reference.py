"""DAPG's expert policy as PyTorch loads it, for the parity test of HiMAQ's reader.

The pickle is loaded by PyTorch's own unpickling (`torch.storage._load_from_bytes`,
`torch._utils._rebuild_tensor_v2`); only the mjrl classes, which are not installed
here, are stood in for by classes with mjrl's `FCNetwork.forward`
(`mjrl/utils/fc_network.py`), and the backend handle pre-1.0 modules pickled
(`torch.nn.backends.thnn`, gone from PyTorch) by None.

stdin: {"policy": PATH, "observations": [[...], ...]}
stdout: {"mean_float32": [[...]], "mean_float64": [[...]], "hidden_sizes": [...]}
  mean_float32 as mjrl computes it (float32 observations, float32 weights);
  mean_float64 the same network cast to float64.
"""
import json
import pickle
import sys

import torch
import torch.nn as nn


class FCNetwork(nn.Module):
    def forward(self, x):
        out = (x - self.in_shift) / (self.in_scale + 1e-8)
        for layer in self.fc_layers[:-1]:
            out = self.nonlinearity(layer(out))
        out = self.fc_layers[-1](out)
        return out * self.out_scale + self.out_shift


class MLP:
    pass


class PolicyUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) == ("mjrl.utils.fc_network", "FCNetwork"):
            return FCNetwork
        if (module, name) == ("mjrl.policies.gaussian_mlp", "MLP"):
            return MLP
        if (module, name) == ("torch.nn.backends.thnn", "_get_thnn_function_backend"):
            return lambda: None
        return super().find_class(module, name)


request = json.load(sys.stdin)
with open(request["policy"], "rb") as f:
    policy = PolicyUnpickler(f).load()
net = policy.model
obs = torch.tensor(request["observations"], dtype=torch.float64)
with torch.no_grad():
    mean32 = net(obs.float()).double()
    for name in ("in_shift", "in_scale", "out_shift", "out_scale"):
        setattr(net, name, getattr(net, name).double())
    net.fc_layers.double()
    mean64 = net(obs)
print(json.dumps({
    "mean_float32": mean32.tolist(),
    "mean_float64": mean64.tolist(),
    "hidden_sizes": [layer.out_features for layer in net.fc_layers[:-1]],
    "log_std": policy.log_std.double().tolist(),
}))
