"""BGE on RLlib (Ray's reinforcement-learning library, its new API stack).

    from bge.rllib import ppo_config
    algo = ppo_config("exp3", num_envs=16).build_algo()
    for _ in range(10):
        algo.train()

- **The environment** is registered with Tune as ``"bge"`` (:func:`register`): its creator
  returns :class:`bge.GripperEnv` for one environment and, when RLlib asks for a vector
  (``gym_env_vectorize_mode="vector_entry_point"``, what :func:`ppo_config` sets), the
  native :class:`bge.VectorEnv`, whose environments step in Rust threads into shared
  buffers, instead of a Python copy per environment. ``env_config`` holds
  :class:`bge.GripperEnv`'s keywords (``level``, ``obs_type``, SPEC §7 overrides).
- **The network** is :class:`NatureCnnModule`, SPEC §10's: the Nature CNN's convolutions
  shared by an actor (FC 512 → 4 logits) and a critic (FC 512 → 1), over the raw uint8
  observation (divided by 255 inside, as the engine's models do). It is the network of the
  engine's PPO contract, layer for layer, so a trained module becomes an engine model by
  copying its weights into SB3's ``CnnPolicy`` (:func:`to_sb3`, used by
  ``bge-rllib-train``, which exports through ``bge-export``), and a shipped
  model is a starting point (:func:`from_sb3`).

RLlib pins ``gymnasium==1.2.2``; ``tools/requirements.txt`` follows it.
"""
from __future__ import annotations

ENV_NAME = "bge"

#: SPEC §10's layer names in SB3's ``CnnPolicy`` (bge-train's "spec" network) for
#: each of this module's parameters.
_SB3_NAMES = {
    "trunk.0": "features_extractor.cnn.0",
    "trunk.2": "features_extractor.cnn.2",
    "trunk.4": "features_extractor.cnn.4",
    "pi.0": "mlp_extractor.policy_net.0",
    "logits": "action_net",
    "vf.0": "mlp_extractor.value_net.0",
    "value": "value_net",
}


def to_sb3(weights: dict) -> dict:
    """:class:`NatureCnnModule` weights (``algo.learner_group.get_weights()[module_id]``)
    as a state dict of SB3's ``CnnPolicy`` for the engine's PPO network (the shared trunk
    under each of SB3's three names for it)."""
    import torch

    out = {}
    for name, t in weights.items():
        layer, _, kind = name.rpartition(".")
        if layer not in _SB3_NAMES:
            raise KeyError(f"{name}: not a NatureCnnModule weight")
        t = torch.as_tensor(t).detach().clone()
        sb3 = _SB3_NAMES[layer]
        out[f"{sb3}.{kind}"] = t
        if sb3.startswith("features_extractor."):
            for alias in ("pi_features_extractor.", "vf_features_extractor."):
                out[alias + sb3[len("features_extractor."):] + "." + kind] = t
    return out


def from_sb3(state: dict) -> dict:
    """An SB3 ``CnnPolicy`` state dict of the engine's PPO network (what
    ``bge-distill`` reads from a shipped model) as :class:`NatureCnnModule` weights; a
    missing layer is a KeyError naming it."""
    out = {}
    for layer, sb3 in _SB3_NAMES.items():
        for kind in ("weight", "bias"):
            key = f"{sb3}.{kind}"
            if key not in state:
                raise KeyError(f"the model has no {key}: not the SPEC §10 PPO network")
            out[f"{layer}.{kind}"] = state[key]
    return out


def make_env(config):
    """The creator RLlib calls: ``bge.VectorEnv(num_envs, **config)`` when ``config`` has
    ``num_envs`` (RLlib's vector entry point), else ``bge.GripperEnv(**config)``."""
    from . import GripperEnv, VectorEnv

    cfg = dict(config)
    n = cfg.pop("num_envs", None)
    return GripperEnv(**cfg) if n is None else VectorEnv(int(n), **cfg)


def register(name: str = ENV_NAME) -> str:
    """Registers :func:`make_env` with Tune under ``name`` (RLlib's env runners, local or
    on a cluster, find it there) and returns the name."""
    from ray.tune.registry import register_env

    register_env(name, make_env)
    return name


def _module_class():
    # Built on first use: importing bge must not import torch or RLlib.
    global _CLASS
    if _CLASS is not None:
        return _CLASS
    from torch import nn
    from ray.rllib.core.columns import Columns

    from .nets import flat_features, nature_convs
    from ray.rllib.core.rl_module.apis import ValueFunctionAPI
    from ray.rllib.core.rl_module.torch import TorchRLModule

    class _NatureCnnModule(TorchRLModule, ValueFunctionAPI):
        """SPEC §10's actor-critic: shared Nature convolutions (3136 features at 84 × 84),
        FC 512 ReLU → logits for the actor, FC 512 ReLU → 1 for the critic."""

        def setup(self):
            shape = self.observation_space.shape
            self.trunk = nature_convs(shape[0])
            n_flat = flat_features(self.trunk, shape)
            self.pi = nn.Sequential(nn.Linear(n_flat, 512), nn.ReLU())
            self.logits = nn.Linear(512, int(self.action_space.n))
            self.vf = nn.Sequential(nn.Linear(n_flat, 512), nn.ReLU())
            self.value = nn.Linear(512, 1)
            # SB3's initialisation for this network: orthogonal, gain sqrt(2) in the trunk
            # and hidden layers, 0.01 for the logits and 1 for the value.
            for m, gain in ((self.trunk[0], 2 ** 0.5), (self.trunk[2], 2 ** 0.5), (self.trunk[4], 2 ** 0.5),
                            (self.pi[0], 2 ** 0.5), (self.vf[0], 2 ** 0.5), (self.logits, 0.01), (self.value, 1.0)):
                nn.init.orthogonal_(m.weight, gain)
                nn.init.zeros_(m.bias)

        def _features(self, batch):
            return self.trunk(batch[Columns.OBS].float() / 255.0)

        def _forward(self, batch, **kwargs):
            return {Columns.ACTION_DIST_INPUTS: self.logits(self.pi(self._features(batch)))}

        def _forward_train(self, batch, **kwargs):
            f = self._features(batch)
            return {Columns.ACTION_DIST_INPUTS: self.logits(self.pi(f)), Columns.EMBEDDINGS: f}

        def compute_values(self, batch, embeddings=None):
            f = self._features(batch) if embeddings is None else embeddings
            return self.value(self.vf(f)).squeeze(-1)

    _NatureCnnModule.__name__ = _NatureCnnModule.__qualname__ = "NatureCnnModule"
    _CLASS = _NatureCnnModule
    return _CLASS


_CLASS = None


def __getattr__(name):
    # `bge.rllib.NatureCnnModule`, built on first access.
    if name == "NatureCnnModule":
        return _module_class()
    raise AttributeError(name)


def ppo_config(level: str = "default", *, num_envs: int = 8, num_env_runners: int = 0, env_config: dict | None = None,
               **training):
    """An RLlib ``PPOConfig`` for ``level`` with BGE's native vector env on every env runner
    (``num_envs`` environments each; ``num_env_runners`` 0 samples in the driver) and
    :class:`NatureCnnModule`. ``training`` goes to ``PPOConfig.training`` (``lr``,
    ``train_batch_size_per_learner``, ``minibatch_size``, ``num_epochs``, ``gamma``, ...)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    register()
    cfg = {"level": level, **(env_config or {})}
    config = (PPOConfig()
              .environment(ENV_NAME, env_config=cfg)
              .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=num_envs,
                           gym_env_vectorize_mode="vector_entry_point")
              .rl_module(rl_module_spec=RLModuleSpec(module_class=_module_class())))
    if training:
        config = config.training(**training)
    return config
