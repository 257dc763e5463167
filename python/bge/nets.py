"""The networks of SPEC §10, defined once for every framework that trains or reads them:
the Nature CNN's convolutions (`nature_convs`), SB3's features extractor over them
(`nature_trunk_class`, used by `bge.train`, `bge.distill`, `bge.finetune`, `bge.convert` and
read by `bge.export`), the same layers in RLlib's module (`bge.rllib`), and the state
teacher's MLP. torch is imported only when a network is built."""
from __future__ import annotations

#: The state teacher's network (`bge-train --obs state`): separate actor and critic MLPs.
STATE_NET = [256, 256]


def nature_convs(n_in: int):
    """The Nature CNN's three convolutions (ReLU after each) and a flatten: 3136 features
    from an 84 × 84 input of `n_in` channels. Its parameters are `0.*`, `2.*` and `4.*`."""
    from torch import nn

    return nn.Sequential(
        nn.Conv2d(n_in, 32, kernel_size=8, stride=4), nn.ReLU(),
        nn.Conv2d(32, 64, kernel_size=4, stride=2), nn.ReLU(),
        nn.Conv2d(64, 64, kernel_size=3, stride=1), nn.ReLU(),
        nn.Flatten())


def flat_features(module, shape) -> int:
    """How many features `module` makes of one input of `shape` ([C, H, W])."""
    import torch

    with torch.no_grad():
        return int(module(torch.zeros((1, *shape))).shape[1])


_TRUNK = None


def nature_trunk_class():
    """SPEC §10's shared trunk for PPO/A2C: `nature_convs` (3136 features), without SB3
    NatureCNN's own FC 512 (the actor and critic get an FC 512 each through net_arch). Built
    in a function so cloudpickle stores it by value in the zip: loading the model does not
    need this module."""
    global _TRUNK
    if _TRUNK is None:
        from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

        convs, features = nature_convs, flat_features

        class NatureCNNTrunk(BaseFeaturesExtractor):
            def __init__(self, observation_space, features_dim: int = 0):
                cnn = convs(observation_space.shape[0])
                super().__init__(observation_space, features(cnn, observation_space.shape))
                self.cnn = cnn

            def forward(self, observations):
                return self.cnn(observations)

        _TRUNK = NatureCNNTrunk
    return _TRUNK


def default_policy_kwargs(algo: str, arch: str, obs_type: str = "pixels") -> dict:
    """SB3's policy_kwargs of SPEC §10's network for `algo` (`arch` "spec"; "sb3": SB3's
    own CnnPolicy), or of the state teacher's MLP (`obs_type` "state")."""
    from torch import nn

    if obs_type != "pixels":
        if algo == "dqn":
            return dict(net_arch=STATE_NET, activation_fn=nn.ReLU)
        return dict(net_arch=dict(pi=STATE_NET, vf=STATE_NET), activation_fn=nn.ReLU)
    if algo == "dqn" or arch == "sb3":
        return {}  # DQN CnnPolicy is already NatureCNN (FC 512) -> the Q-values
    return dict(features_extractor_class=nature_trunk_class(), features_extractor_kwargs={},
                net_arch=dict(pi=[512], vf=[512]), activation_fn=nn.ReLU)


def describe_arch(algo: str, arch: str, obs_type: str = "pixels") -> str:
    """One line naming the network `default_policy_kwargs` builds."""
    from . import ACTIONS

    if obs_type != "pixels":
        mlp = " -> ".join(str(n) for n in STATE_NET)
        head = f"{ACTIONS} Q-values" if algo == "dqn" else f"actor {ACTIONS} logits; critic MLP " + mlp + " -> 1"
        return f"state vector -> MLP {mlp} (ReLU) -> {head} (SB3 MlpPolicy)"
    if algo == "dqn":
        return f"NatureCNN (3 convs, FC 512) -> {ACTIONS} Q-values (SB3 DQN CnnPolicy)"
    if arch == "sb3":
        return f"SB3 CnnPolicy: NatureCNN with a shared FC 512 -> actor {ACTIONS} / critic 1"
    return f"SPEC §10: shared Nature convs (3136) -> FC 512 ReLU actor -> {ACTIONS} logits, FC 512 ReLU critic -> 1"
