"""Seconds per call of fastdtw(a, b, radius=1, dist=euclidean) on the pairs given
as JSON on stdin ({"pairs": [[a, b], ...], "repeats": R}); prints {"fastdtw_s": ...}."""
import json
import sys
import time

import numpy as np
from fastdtw import fastdtw
from scipy.spatial.distance import euclidean

request = json.load(sys.stdin)
pairs = [(np.array(a), np.array(b)) for a, b in request["pairs"]]
start = time.perf_counter()
for _ in range(request["repeats"]):
    for a, b in pairs:
        fastdtw(a, b, radius=1, dist=euclidean)
print(json.dumps({"fastdtw_s": (time.perf_counter() - start) / (request["repeats"] * len(pairs))}))
