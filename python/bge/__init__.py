"""BGE as a Gymnasium environment.

``GripperEnv`` is one environment; ``VectorEnv`` steps many in Rust threads; ``bge.sb3``
has a Stable-Baselines3 ``VecEnv`` over the same native vector. After ``import bge``,
``gymnasium.make("bge/Gripper-v1", level="exp3", **overrides)`` works too, and
``gymnasium.make_vec("bge/Gripper-v1", num_envs=8, level="exp3")`` returns the native
``VectorEnv`` (not Python copies); ``BGE-v0`` is an alias of the same registration. A level
is a RON file path or the name of a shipped level (``default``, ``exp1`` … ``exp6``;
``bge.LEVELS_DIR``). An episode ends at the level's own ``max_timesteps`` (the env truncates
it itself, so the registration has no ``max_episode_steps`` and ``gym.make`` adds no
``TimeLimit``); ``max_timesteps=N`` overrides it (``make_vec``'s ``max_episode_steps=N`` is the
same parameter; ``gym.make``'s adds Gymnasium's ``TimeLimit`` at N over the level's own end).

The facts the engine defines are read from the binding, never restated: ``ACTIONS`` (the
action count), ``PHYSICS_HZ`` (frames per second = ``PHYSICS_HZ / agent_act_repeat``),
``DEFAULT_MAX_TIMESTEPS`` (SPEC §7) and ``state_layout(clutter_items)`` (the state vector's
fields and slices; ``GripperEnv.state_layout()`` for an env's own).

Description
    A top-down gripper pushes a goal object onto a target among clutter (SPEC §1).
Action Space
    ``Discrete(4)``: 0 forward, 1 backward, 2 turn left, 3 turn right. Anything else raises
    ``ValueError``.
Observation Space
    ``obs_type="pixels"`` (default): ``Box(0, 255, (agent_history_len × (1 or 3), 84, 84),
    uint8)``, the last frames, oldest first, agent-centric by default (SPEC §4).
    ``obs_type="state"``: ``Box(-inf, inf, (D,), float32)``, the state vector (gripper
    velocity and spin, goal, target and clutter relative to the gripper, masks and in-view
    flags; layout in ``levels/README.md``); no frame is rendered, so it runs at physics
    speed. ``obs_type="both"``: ``Dict(pixels=..., state=...)``.
Rewards
    ``reward_func``: sparse, sparse_step, shaped_naive, shaped_budget, shaped_complex (SPEC §5).
Starting State
    Drawn per episode from the reset seed, or the level's fixed layout (SPEC §2). An unseeded
    first reset draws its seed from the OS's entropy (distinct per vector sub-environment);
    ``reset(options=...)`` is refused with ``ValueError`` (set parameters at construction).
Episode End
    Termination: success (goal on target; ``info["is_success"]``) or failure (a body's
    centre left the world; ``info["left_world"]``). Truncation: ``max_timesteps`` steps.
Arguments
    ``level`` (path to a RON level or a shipped level's name), ``obs_type`` (above), ``render_mode`` (None or "rgb_array": the 800 × 800
    frame), ``curriculum`` ("progress" grows with successes, "final" is the last stage),
    and every SPEC §7 key as a keyword argument (``max_timesteps=100``, ``grayscale=False``…).
    A bad key or value raises ``ValueError``; a missing level ``FileNotFoundError``.
Version History
    v1 (``bge/Gripper-v1``; ``BGE-v0`` is its alias): the state vector's layout version 2
    (world positions and clutter velocities, ``state_layout``), and the level's own
    ``max_timesteps`` instead of a registered ``max_episode_steps`` of 300.
    v0: the first release.
"""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from ._bge import (ACTIONS, DEFAULT_ACT_REPEAT, DEFAULT_MAX_TIMESTEPS, PHYSICS_HZ, NativeEnv, NativeVectorEnv,
                   Recording, SimState, __version__, episode_seed, metrics, state_layout)

__all__ = ["GripperEnv", "VectorEnv", "NativeEnv", "NativeVectorEnv", "Recording", "SimState", "__version__", "episode_seed",
           "metrics", "evaluate_seeded", "OBS_TYPES", "ENV_ID", "ENV_ALIASES", "ACTIONS", "PHYSICS_HZ",
           "DEFAULT_MAX_TIMESTEPS", "state_layout", "LEVELS_DIR", "resolve_level"]

OBS_TYPES = ("pixels", "state", "both")

#: The levels shipped with the package (a copy of the repository's ``levels/``).
LEVELS_DIR = Path(__file__).resolve().parent / "levels"

#: The Gymnasium id, and the older ids registered for the same environment.
ENV_ID = "bge/Gripper-v1"
ENV_ALIASES = ("BGE-v0",)


def resolve_level(level: str | os.PathLike) -> str:
    """A level file: ``level`` itself if it is a file, else a shipped level by name
    (``"exp3"`` or ``"exp3.ron"``). Raises ``FileNotFoundError`` naming what was tried."""
    p = Path(level)
    if p.is_file():
        return os.fspath(p)
    name = p.name if p.suffix == ".ron" else f"{p.name}.ron"
    if p.parent == Path(".") or os.fspath(p.parent) == "levels":
        cand = LEVELS_DIR / name
        if cand.is_file():
            return os.fspath(cand)
    shipped = sorted(q.stem for q in LEVELS_DIR.glob("*.ron")) if LEVELS_DIR.is_dir() else []
    raise FileNotFoundError(f"{os.fspath(level)}: no such level file, and not a shipped level name "
                            f"(shipped: {', '.join(shipped) or 'none'})")


def _entropy_seed() -> int:
    """A fresh 63-bit seed from the OS's entropy (Gymnasium's convention for unseeded resets)."""
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(1))


def _check_options(options):
    if options:
        raise ValueError(f"reset(options=...) is not supported by BGE (found keys {sorted(options)}); "
                         "set parameters when making the environment")


def _fps(config) -> float:
    """Decisions per second of an env's config: the physics rate over its action repeat."""
    return float(PHYSICS_HZ) / float(config["agent_act_repeat"])


def _steps_override(overrides: dict, max_episode_steps) -> dict:
    """Gymnasium's ``max_episode_steps`` is BGE's ``max_timesteps`` (one parameter)."""
    if max_episode_steps is None:
        return overrides
    if "max_timesteps" in overrides and int(overrides["max_timesteps"]) != int(max_episode_steps):
        raise ValueError(f"max_episode_steps={max_episode_steps} and max_timesteps={overrides['max_timesteps']} disagree")
    return dict(overrides, max_timesteps=int(max_episode_steps))


def _spaces(obs_type: str, obs_shape, state_len: int):
    if obs_type not in OBS_TYPES:
        raise ValueError(f"obs_type must be one of {OBS_TYPES}, found {obs_type!r}")
    pixels = spaces.Box(0, 255, obs_shape, np.uint8)
    state = spaces.Box(-np.inf, np.inf, (state_len,), np.float32)
    if obs_type == "pixels":
        return pixels
    if obs_type == "state":
        return state
    return spaces.Dict({"pixels": pixels, "state": state})


class GripperEnv(gym.Env):
    """One BGE environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": PHYSICS_HZ / DEFAULT_ACT_REPEAT}

    def __init__(self, level: str | os.PathLike = "default", render_mode: str | None = None,
                 curriculum: str = "progress", obs_type: str = "pixels", **overrides):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', found {render_mode!r}")
        self.observation_space = None
        self._env = NativeEnv(resolve_level(level), overrides, curriculum)
        self._seeded = False
        self.obs_type = obs_type
        self.observation_space = _spaces(obs_type, self._env.obs_shape, self._env.state_len)
        self._env.set_pixels(obs_type != "state")
        self.render_mode = render_mode
        self.config = self._env.config()
        self.metadata = dict(self.metadata, render_fps=_fps(self.config))
        self.action_space = spaces.Discrete(ACTIONS)

    def _obs(self, pixels):
        if self.obs_type == "pixels":
            return pixels
        if self.obs_type == "state":
            return self._env.state()
        return {"pixels": pixels, "state": self._env.state()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``seed`` draws the episode's layout; without one, the first reset draws a seed
        from the OS's entropy and later ones continue that episode stream."""
        self._check_open()
        _check_options(options)
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = _entropy_seed()
        self._seeded = True
        obs, info = self._env.reset(seed)
        return self._obs(obs), info

    def _check_open(self):
        if self._env is None:
            raise RuntimeError("the environment is closed: make a new one")

    def close(self):
        """Frees the native environment; ``reset`` and ``step`` raise after it (a second
        ``close`` does nothing)."""
        self._env = None
        super().close()

    def step(self, action):
        self._check_open()
        obs, reward, terminated, truncated, info = self._env.step(action)
        return self._obs(obs), reward, terminated, truncated, info

    def state_layout(self) -> dict:
        """This env's state-vector layout (``bge.state_layout`` for its clutter slots)."""
        return state_layout(int(self.config["clutter_items"]))

    def expert_action(self) -> int:
        """The privileged expert's action (0..3) for the current state."""
        self._check_open()
        return self._env.expert_action()

    def render(self):
        self._check_open()
        if self.render_mode == "rgb_array":
            return self._env.render()
        return None

    def body_states(self):
        """Every body's ``(name, (x, y, angle), (vx, vy, w))``, from the physics engine."""
        self._check_open()
        return self._env.body_states()

    def get_state(self) -> SimState:
        """Everything that decides the future: the physics engine's whole state and the
        episode's bookkeeping, frame stack, curriculum progress and random stream
        (``SimState``; it pickles)."""
        self._check_open()
        return self._env.get_state()

    def set_state(self, state: SimState) -> None:
        """Loads a ``get_state()`` of an environment of the same level (in this process or,
        pickled, another): from here on this one continues exactly as that one did. A state
        of another level raises ``ValueError``."""
        self._check_open()
        self._env.set_state(state)
        self._seeded = True


class VectorEnv(gym.vector.VectorEnv):
    """``num_envs`` BGE environments stepped together in Rust threads.

    Observations are written into one preallocated array; ``copy=True`` (the default, as in
    Gymnasium's own vector envs) returns a copy of it, ``copy=False`` the array itself, which
    the next ``step`` overwrites. Autoreset follows Gymnasium 1.x (``NEXT_STEP``): the step
    after an episode ends resets that environment and returns its first observation with
    reward 0 and no flags.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": PHYSICS_HZ / DEFAULT_ACT_REPEAT, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, level: str | os.PathLike = "default", *, threads: int | None = None,
                 curriculum: str = "progress", copy: bool = True, render_mode: str | None = None,
                 obs_type: str = "pixels", max_episode_steps: int | None = None, **overrides):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', found {render_mode!r}")
        overrides = _steps_override(overrides, max_episode_steps)
        self._native = NativeVectorEnv(num_envs, resolve_level(level), overrides, curriculum, threads, "next_step")
        self.num_envs = num_envs
        self.copy = copy
        self.render_mode = render_mode
        self.obs_type = obs_type
        self._seeded = False
        self.config = self._native.config()
        self.metadata = dict(self.metadata, render_fps=_fps(self.config))
        self.single_observation_space = _spaces(obs_type, self._native.obs_shape, self._native.state_len)
        self._native.set_pixels(obs_type != "state")
        self.single_action_space = spaces.Discrete(ACTIONS)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._obs, self._rewards, self._terminated, self._truncated, _ = self._native.buffers()

    def _infos(self):
        return self._native.info_arrays()

    def _out(self, a):
        return a.copy() if self.copy else a

    def _observation(self):
        if self.obs_type == "pixels":
            return self._out(self._obs)
        state = self._out(self._native.states())
        if self.obs_type == "state":
            return state
        return {"pixels": self._out(self._obs), "state": state}

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """``seed``: one int (environment i gets seed + i) or one per environment. Without
        one, the first reset draws a distinct seed per environment from the OS's entropy;
        later ones continue each environment's episode stream."""
        self._check_open()
        _check_options(options)
        if seed is None and not self._seeded:
            seed = [_entropy_seed() for _ in range(self.num_envs)]
        self._seeded = True
        self._native.reset(seed)
        return self._observation(), self._infos()

    def _check_open(self):
        if self._native is None:
            raise RuntimeError("the vector environment is closed: make a new one")

    def step(self, actions):
        self._check_open()
        a = np.asarray(actions)
        # One action per environment, as the action space says: a (2, 2) array for 4
        # environments is a mistake, not a layout to flatten.
        if a.shape != (self.num_envs,):
            raise ValueError(f"expected actions of shape ({self.num_envs},), one per environment, found shape {a.shape}")
        self._native.step(a)
        return (self._observation(), self._rewards.astype(np.float64), self._out(self._terminated),
                self._out(self._truncated), self._infos())

    def get_state(self, i: int) -> SimState:
        """Sub-environment ``i``'s state (``SimState``, as ``GripperEnv.get_state``)."""
        self._check_open()
        return self._native.get_state(i)

    def set_state(self, i: int, state: SimState) -> None:
        """Loads a state (of this level) into sub-environment ``i``: it continues exactly as
        the environment that saved it."""
        self._check_open()
        self._native.set_state(i, state)

    def state_layout(self) -> dict:
        """The sub-environments' state-vector layout (``bge.state_layout`` for their clutter slots)."""
        return state_layout(int(self.config["clutter_items"]))

    def expert_actions(self) -> np.ndarray:
        """The privileged expert's action for every environment's current state (int64
        ``[num_envs]``): the labels of DAgger, whoever drives."""
        self._check_open()
        return self._native.expert_actions().copy()

    def render(self):
        self._check_open()
        if self.render_mode == "rgb_array":
            return tuple(self._native.render(i) for i in range(self.num_envs))
        return None

    def close_extras(self, **kwargs):
        """Frees the native environments; ``reset`` and ``step`` raise after it."""
        self._native = None
        self._obs = self._rewards = self._terminated = self._truncated = None


for _id in (ENV_ID, *ENV_ALIASES):
    gym.register(id=_id, entry_point="bge:GripperEnv", vector_entry_point="bge:VectorEnv")

from .evaluation import evaluate_seeded  # noqa: E402  (the tools' seeded evaluation of a Python-side policy)
