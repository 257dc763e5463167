"""A Stable-Baselines3 ``VecEnv`` over BGE's native vector environment.

All environments step in Rust threads; SB3's immediate autoreset is done in Rust too, with
the final observation in ``infos[i]["terminal_observation"]`` and ``is_success`` set at the
end of every episode (SB3's ``EvalCallback`` and ``Monitor`` read it).

``obs_type="state"`` observes the documented float32 state vector instead of the pixels
(the raster is skipped, so training runs at physics speed): the privileged teacher that
``bge-distill --teacher`` distils into a pixel student.

``demo_starts`` (rows of ``NativeVectorEnv.snapshots()``, e.g. the states of the expert's
successful episodes from ``research/demo_starts.py``) starts a share ``demo_start_prob`` of the
episodes from a state a demonstration visited instead of a fresh layout (reference-state
initialisation): a learner sees the late stages of the task, pushing the goal home, from
its first updates instead of only after it has learnt to get there.
"""

from __future__ import annotations

import os

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from . import _entropy_seed, _fps, resolve_level
from ._bge import ACTIONS, NativeVectorEnv, state_layout


class SubEnv:
    """What ``get_attr``/``set_attr``/``env_method`` reach for environment ``index``: a view
    of one native sub-environment (its attributes read through to the vector; attributes
    you set are kept here, per environment)."""

    def __init__(self, vec: "BgeVecEnv", index: int):
        self._vec = vec
        self.index = index

    @property
    def render_mode(self):
        return self._vec._render_mode

    @property
    def metadata(self):
        return {"render_modes": ["rgb_array"], "render_fps": _fps(self._vec.config)}

    @property
    def config(self):
        return self._vec.config

    @property
    def obs_type(self):
        return self._vec.obs_type

    def render(self):
        """The 800 × 800 RGB frame (None unless render_mode is "rgb_array")."""
        return self._vec._native.render(self.index) if self.render_mode == "rgb_array" else None

    def expert_action(self) -> int:
        """The privileged expert's action for this environment's current state."""
        return self._vec._native.expert_action(self.index)


class BgeVecEnv(VecEnv):
    def __init__(self, num_envs: int, level: str | os.PathLike = "default", *, seed: int | None = None,
                 threads: int | None = None, curriculum: str = "progress", obs_type: str = "pixels",
                 render_mode: str | None = None, demo_starts: np.ndarray | None = None,
                 demo_start_prob: float = 0.5, **overrides):
        if obs_type not in ("pixels", "state"):
            raise ValueError(f"obs_type must be 'pixels' or 'state', not {obs_type!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', found {render_mode!r}")
        self._render_mode = render_mode
        self._native = NativeVectorEnv(num_envs, resolve_level(level), overrides, curriculum, threads, "same_step")
        self._subs = [SubEnv(self, i) for i in range(num_envs)]
        self._seeded = False
        self.config = self._native.config()
        self.obs_type = obs_type
        if obs_type == "state":
            self._native.set_pixels(False)
            obs_space = spaces.Box(-np.inf, np.inf, (self._native.state_len,), np.float32)
        else:
            obs_space = spaces.Box(0, 255, self._native.obs_shape, np.uint8)
        super().__init__(num_envs, obs_space, spaces.Discrete(ACTIONS))
        self._obs, self._rewards, self._terminated, self._truncated, self._final = self._native.buffers()
        if obs_type == "state":
            self._obs = self._native.states()  # rewritten in place by every states() call
            self._final = self._native.final_states()
        self._actions = None
        self._demo = None
        if demo_starts is not None:
            demo = np.ascontiguousarray(demo_starts, dtype=np.float32)
            if demo.ndim != 2 or demo.shape[1] != self._native.snapshot_len or len(demo) == 0:
                raise ValueError(f"demo_starts must be a non-empty [K, {self._native.snapshot_len}] array of this "
                                 f"level's snapshots, found shape {demo.shape}")
            if not 0.0 <= demo_start_prob <= 1.0:
                raise ValueError(f"demo_start_prob must lie in [0, 1], found {demo_start_prob}")
            self._demo = demo
            self._demo_prob = float(demo_start_prob)
            self._demo_rng = np.random.default_rng(seed)
        if seed is not None:
            self.seed(seed)

    def reset(self):
        seeds = list(getattr(self, "_seeds", [None] * self.num_envs))
        if any(s is not None for s in seeds):
            self._native.reset([None if s is None else int(s) for s in seeds])
        elif not self._seeded:  # unseeded: a distinct seed per environment from the OS's entropy
            self._native.reset([_entropy_seed() for _ in range(self.num_envs)])
        else:
            self._native.reset(None)
        self._seeded = True
        self._demo_restarts(range(self.num_envs))
        self._refresh_state()
        if hasattr(self, "_reset_seeds"):
            self._reset_seeds()
        if hasattr(self, "_reset_options"):
            self._reset_options()
        return self._obs.copy()

    def step_async(self, actions):
        self._actions = np.asarray(actions).reshape(-1)

    def step_wait(self):
        self._native.step(self._actions)
        self._refresh_state()
        dones = self._terminated | self._truncated
        infos = [{} for _ in range(self.num_envs)]
        if dones.any():
            if self.obs_type == "state":
                self._native.final_states()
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
            if self._demo_restarts(np.flatnonzero(dones)):
                self._refresh_state()
        return self._obs.copy(), self._rewards.copy(), dones, infos

    def _demo_restarts(self, envs) -> bool:
        """Starts each of ``envs``' new episodes from a demonstration state with probability
        ``demo_start_prob``; whether any was."""
        if self._demo is None:
            return False
        any_ = False
        for i in envs:
            if self._demo_rng.random() < self._demo_prob:
                self._native.restore(int(i), self._demo[self._demo_rng.integers(len(self._demo))])
                any_ = True
        return any_

    def _refresh_state(self):
        if self.obs_type == "state":
            self._native.states()

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self._subs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        for i in self._get_indices(indices):
            try:
                setattr(self._subs[i], attr_name, value)
            except AttributeError as e:
                raise AttributeError(f"BgeVecEnv environment {i}: {attr_name!r} is read-only ({e})") from None

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        out = []
        for i in self._get_indices(indices):
            method = getattr(self._subs[i], method_name, None)
            if not callable(method):
                raise AttributeError(f"BgeVecEnv environments have no method {method_name!r}")
            out.append(method(*method_args, **method_kwargs))
        return out

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def get_images(self):
        return [sub.render() for sub in self._subs]


# --------------------------------------------------------------------------- the seen state

#: The state vector's layout, read from the binding (`bge.state_layout`, the table in
#: `src/state.rs`): values before the clutter slots and values per slot.
_LAYOUT = state_layout(0)
STATE_HEAD, STATE_SLOT = _LAYOUT["head_len"], _LAYOUT["slot_len"]


def _indices(*names) -> tuple:
    return tuple(i for n in names for i in range(*_LAYOUT["head"][n]))


#: Each body's "inside the agent's view" flag, and the values that describe it (what a
#: pixel policy cannot know while the body is outside its view): the goal's position,
#: angle, velocity and world position; the target's position and world position. A clutter
#: slot's flag covers the whole slot, its presence included.
GOAL_IN_VIEW = _LAYOUT["head"]["goal_in_view"][0]
GOAL_FIELDS = _indices("goal_position", "goal_angle", "goal_velocity", "goal_world")
TARGET_IN_VIEW = _LAYOUT["head"]["target_in_view"][0]
TARGET_FIELDS = _indices("target_position", "target_world")
SLOT_IN_VIEW = _LAYOUT["slot"]["in_view"][0]


def seen_state_gate(states):
    """The 0/1 gate that keeps of each state vector (torch, `[B, D]`) only what the agent's
    view shows: a body outside the view reads as zeros (a clutter slot as an absent item)."""
    import torch

    d = states.shape[-1]
    slots = (d - STATE_HEAD) // STATE_SLOT
    if d != STATE_HEAD + STATE_SLOT * slots:
        raise ValueError(f"a state vector has {STATE_HEAD} + {STATE_SLOT} x slots values, found {d}")
    gate = torch.ones_like(states)
    gate[:, list(GOAL_FIELDS)] = states[:, GOAL_IN_VIEW:GOAL_IN_VIEW + 1]
    gate[:, list(TARGET_FIELDS)] = states[:, TARGET_IN_VIEW:TARGET_IN_VIEW + 1]
    for k in range(slots):
        o = STATE_HEAD + STATE_SLOT * k
        gate[:, o:o + STATE_SLOT] = states[:, o + SLOT_IN_VIEW:o + SLOT_IN_VIEW + 1]
    return gate


try:
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor as _Extractor
except ImportError:  # pragma: no cover - SB3 is what this module is for
    _Extractor = object


class SeenState(_Extractor):
    """SB3 features extractor for a state policy that must act on what a pixel policy can
    see (`bge-train --obs state --state-view seen`): the state vector with every body
    outside the agent's view zeroed (`seen_state_gate`). It has no weights, so a policy
    trained on the full state (SB3's `FlattenExtractor`) loads into it unchanged, and a
    saved model applies it wherever it is loaded (distillation, fine-tuning, rollouts)."""

    def __init__(self, observation_space):
        super().__init__(observation_space, int(np.prod(observation_space.shape)))

    def forward(self, observations):
        x = observations.flatten(1).float()
        return x * seen_state_gate(x)
