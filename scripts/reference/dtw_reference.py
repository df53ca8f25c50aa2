"""Reference DTW distances for the parity tests: reads JSON {"a": [[...]], "b": [[...]]}
on stdin and prints {"exact": ..., "fastdtw": ...}: a plain O(N*M) DTW with a
Euclidean point cost, and fastdtw(a, b, radius=1, dist=euclidean)."""
import json
import sys

import numpy as np
from fastdtw import fastdtw
from scipy.spatial.distance import euclidean

request = json.load(sys.stdin)
a, b = np.array(request["a"]), np.array(request["b"])
n, m = len(a), len(b)
cost = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
D = np.full((n + 1, m + 1), np.inf)
D[0, 0] = 0.0
for i in range(1, n + 1):
    for j in range(1, m + 1):
        D[i, j] = cost[i - 1, j - 1] + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
fast, _ = fastdtw(a, b, radius=1, dist=euclidean)
json.dump({"exact": float(D[n, m]), "fastdtw": float(fast)}, sys.stdout)
