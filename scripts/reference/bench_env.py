"""Steps per second of a gymnasium-robotics 1.4.2 Adroit env (unwrapped, dense
reward), random actions in [-1, 1], reset every episode_steps. Prints one number."""
import sys
import time

import gymnasium as gym
import gymnasium_robotics
import numpy as np

gym.register_envs(gymnasium_robotics)
IDS = {"door": "AdroitHandDoor-v1", "hammer": "AdroitHandHammer-v1", "pen": "AdroitHandPen-v1", "relocate": "AdroitHandRelocate-v1"}

task, steps, episode_steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
env = gym.make(IDS[task]).unwrapped
env.reset(seed=0)
rng = np.random.default_rng(0)
actions = rng.uniform(-1.0, 1.0, size=(episode_steps, env.action_space.shape[0]))
start = time.perf_counter()
for t in range(steps):
    if t % episode_steps == 0 and t > 0:
        env.reset()
    env.step(actions[t % episode_steps])
print(steps / (time.perf_counter() - start))
