"""Importing this module registers the gymnasium ids of the simulators (and nothing else does).

It exists for gymnasium's ``"module:id"`` form, which imports the module before looking the id up::

    import gymnasium as gym
    env = gym.make("torchrl_dr.envs.gym_registration:torchrl_dr/Pendulum-v0", l=1.5)

Elsewhere call :func:`torchrl_dr.envs.register_gym_envs` (idempotent).
"""

from torchrl_dr.envs.gym_envs import register_gym_envs

register_gym_envs()
