"""The built-in learned prior as a model file: `train-prior --model examples/mlp_prior.py` trains what
`train-prior` trains by default (an MLP over each end's features adjusting the constant-turn step and its
uncertainty; docs/motion_prior.md), and saves it with this file."""

import jax

from motsfusion_jax.core.learned_prior import new_prior


def motion_model(config):
    return new_prior(jax.random.key(0), width=32, depth=2, process_noise=config.process_noise)
