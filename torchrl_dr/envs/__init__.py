"""Simulators (generative models) and environments of torchrl_dr.

Importing this package registers nothing: call :func:`register_gym_envs` for the gymnasium ids.
"""

from torchrl_dr.envs.cartpole import CartpoleSimulator
from torchrl_dr.envs.factory import SIMULATORS, make_simulator
from torchrl_dr.envs.gp_env import GPModelEnv
from torchrl_dr.envs.gym_envs import GYM_IDS, SimulatorGymEnv, register_gym_envs
from torchrl_dr.envs.pendulum import PendulumSimulator
from torchrl_dr.envs.planning_env import PlanningSimulatorEnv
from torchrl_dr.envs.reacher import ReacherSimulator
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.envs.start import StartDistribution
from torchrl_dr.envs.torchrl_env import SimulatorEnv

__all__ = [
    "Simulator",
    "StartDistribution",
    "PendulumSimulator",
    "CartpoleSimulator",
    "ReacherSimulator",
    "SimulatorEnv",
    "PlanningSimulatorEnv",
    "GPModelEnv",
    "SimulatorGymEnv",
    "make_simulator",
    "register_gym_envs",
    "SIMULATORS",
    "GYM_IDS",
]
