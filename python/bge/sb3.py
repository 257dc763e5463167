"""A Stable-Baselines3 ``VecEnv`` over BGE's native vector environment.

All environments step in Rust threads; SB3's immediate autoreset is done in Rust too, with
the final observation in ``infos[i]["terminal_observation"]`` and ``is_success`` set at the
end of every episode (SB3's ``EvalCallback`` and ``Monitor`` read it).
"""

from __future__ import annotations

import os

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ._bge import NativeVectorEnv


class BgeVecEnv(VecEnv):
    def __init__(self, num_envs: int, level: str | os.PathLike = "levels/default.ron", *, seed: int | None = None,
                 threads: int | None = None, curriculum: str = "progress", **overrides):
        self._native = NativeVectorEnv(num_envs, os.fspath(level), overrides, curriculum, threads, "same_step")
        self.config = self._native.config()
        obs_space = spaces.Box(0, 255, self._native.obs_shape, np.uint8)
        super().__init__(num_envs, obs_space, spaces.Discrete(4))
        self._obs, self._rewards, self._terminated, self._truncated, self._final = self._native.buffers()
        self._actions = None
        self.render_mode = None
        if seed is not None:
            self.seed(seed)

    def reset(self):
        seeds = list(getattr(self, "_seeds", [None] * self.num_envs))
        if any(s is not None for s in seeds):
            self._native.reset([None if s is None else int(s) for s in seeds])
        else:
            self._native.reset(None)
        if hasattr(self, "_reset_seeds"):
            self._reset_seeds()
        if hasattr(self, "_reset_options"):
            self._reset_options()
        return self._obs.copy()

    def step_async(self, actions):
        self._actions = np.asarray(actions).reshape(-1)

    def step_wait(self):
        self._native.step(self._actions)
        dones = self._terminated | self._truncated
        infos = [{} for _ in range(self.num_envs)]
        if dones.any():
            finals = self._native.final_infos()
            for i in np.flatnonzero(dones):
                fi = finals[i]
                info = infos[i]
                info["terminal_observation"] = self._final[i].copy()
                info["TimeLimit.truncated"] = bool(self._truncated[i] and not self._terminated[i])
                info["is_success"] = bool(fi["is_success"]) if fi else False
                if fi:
                    info["left_world"] = fi["left_world"]
                    if fi["curriculum"] is not None:
                        info["curriculum"] = fi["curriculum"]
        return self._obs.copy(), self._rewards.copy(), dones, infos

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        n = len(self._get_indices(indices))
        if attr_name == "render_mode":
            return [None] * n
        if attr_name == "config":
            return [self.config] * n
        raise AttributeError(f"BgeVecEnv environments have no attribute {attr_name!r}")

    def set_attr(self, attr_name, value, indices=None):
        raise AttributeError(f"BgeVecEnv environments cannot set {attr_name!r}")

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        raise AttributeError(f"BgeVecEnv environments have no method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def get_images(self):
        return [self._native.render(i) for i in range(self.num_envs)]
