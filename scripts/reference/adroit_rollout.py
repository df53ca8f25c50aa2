"""Reference rollout on the gymnasium-robotics 1.4.2 Adroit envs, for parity tests.

Reads one JSON object on stdin: {"task", "qpos", "qvel", "fields": {...}, "actions": [[...], ...]}.
Resets the env, sets the given state (set_env_state), steps each action through
the unwrapped env, and prints JSON with per-step qpos, qvel, obs, the env's own
reward, the reward by D4RL's formula computed from the same MuJoCo data,
goal_achieved (success), and the terminal by D4RL's rule (pen dropped below
0.075 m; gymnasium-robotics 1.4.2 never terminates, D4RL's pen_v0.py does). Initial values are entry 0 (before any action).
"""
import json
import sys

import gymnasium as gym
import gymnasium_robotics
import numpy as np

gym.register_envs(gymnasium_robotics)

ENV_IDS = {
    "door": "AdroitHandDoor-v1",
    "hammer": "AdroitHandHammer-v1",
    "pen": "AdroitHandPen-v1",
    "relocate": "AdroitHandRelocate-v1",
}


def site(env, name):
    return env.data.site_xpos[env._model_names.site_name2id[name]].copy()


def body(env, name):
    return env.data.xpos[env._model_names.body_name2id[name]].copy()


def d4rl_reward(task, env):
    """D4RL hand_manipulation_suite/*_v0.py, ADD_BONUS_REWARDS = True."""
    d = env.data
    if task == "door":
        hinge = d.qpos[env.door_hinge_addrs]
        r = -0.1 * np.linalg.norm(site(env, "S_grasp") - site(env, "S_handle"))
        r += -0.1 * (hinge - 1.57) * (hinge - 1.57)
        r += -1e-5 * np.sum(d.qvel**2)
        r += 2 if hinge > 0.2 else 0
        r += 8 if hinge > 1.0 else 0
        r += 10 if hinge > 1.35 else 0
        return float(r)
    if task == "hammer":
        obj, palm = body(env, "Object"), site(env, "S_grasp")
        tool, target, goal = site(env, "tool"), site(env, "S_target"), site(env, "nail_goal")
        r = -0.1 * np.linalg.norm(palm - obj)
        r -= np.linalg.norm(tool - target)
        r -= 10 * np.linalg.norm(target - goal)
        r -= 1e-2 * np.linalg.norm(d.qvel.ravel())
        r += 2 if (obj[2] > 0.04 and tool[2] > 0.04) else 0
        r += 25 if np.linalg.norm(target - goal) < 0.020 else 0
        r += 75 if np.linalg.norm(target - goal) < 0.010 else 0
        return float(r)
    if task == "pen":
        obj = body(env, "Object")
        dist = np.linalg.norm(obj - site(env, "eps_ball"))
        obj_orien = (site(env, "object_top") - site(env, "object_bottom")) / env.pen_length
        tar_orien = (site(env, "target_top") - site(env, "target_bottom")) / env.tar_length
        sim = np.dot(obj_orien, tar_orien)
        r = -dist + sim
        r += 10 if (dist < 0.075 and sim > 0.9) else 0
        r += 50 if (dist < 0.075 and sim > 0.95) else 0
        r -= 5 if obj[2] < 0.075 else 0
        return float(r)
    obj, palm, target = body(env, "Object"), site(env, "S_grasp"), site(env, "target")
    r = -0.1 * np.linalg.norm(palm - obj)
    if obj[2] > 0.04:
        r += 1.0
        r += -0.5 * np.linalg.norm(palm - target)
        r += -0.5 * np.linalg.norm(obj - target)
    r += 10.0 if np.linalg.norm(obj - target) < 0.1 else 0
    r += 20.0 if np.linalg.norm(obj - target) < 0.05 else 0
    return float(r)


def main():
    request = json.load(sys.stdin)
    task = request["task"]
    env = gym.make(ENV_IDS[task]).unwrapped
    env.reset(seed=0)
    state = {"qpos": np.array(request["qpos"]), "qvel": np.array(request["qvel"])}
    state.update({k: np.array(v) for k, v in request["fields"].items()})
    env.set_env_state(state)
    obs = env._get_obs()
    out = {"qpos": [env.data.qpos.tolist()], "qvel": [env.data.qvel.tolist()], "obs": [obs.tolist()],
           "reward_env": [], "reward_d4rl": [], "goal": [], "terminated_d4rl": []}
    for action in request["actions"]:
        obs, reward, _, _, info = env.step(np.array(action, dtype=np.float64))
        out["qpos"].append(env.data.qpos.tolist())
        out["qvel"].append(env.data.qvel.tolist())
        out["obs"].append(obs.tolist())
        out["reward_env"].append(float(reward))
        out["reward_d4rl"].append(d4rl_reward(task, env))
        out["goal"].append(bool(info["success"]))
        out["terminated_d4rl"].append(task == "pen" and bool(body(env, "Object")[2] < 0.075))
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
