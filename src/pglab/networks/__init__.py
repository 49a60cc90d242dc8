"""flax.linen networks shared by the deep agents: MLPs, actors and twin critics."""

from pglab.networks.mlp import (ACTIVATIONS, MLP, DeterministicActor, TanhGaussianActor,
                                EnsembleCritic, FlatModule, flat_module,
                                tanh_gaussian_sample, tanh_gaussian_mode)

__all__ = ["ACTIVATIONS", "MLP", "DeterministicActor", "TanhGaussianActor", "EnsembleCritic", "FlatModule", "flat_module",
           "tanh_gaussian_sample", "tanh_gaussian_mode"]

from pglab.networks.policy import CategoricalPolicyNet, GaussianPolicyNet, ValueNet

__all__ += ["CategoricalPolicyNet", "GaussianPolicyNet", "ValueNet"]
