"""Simulators (generative models) and environments of torchrl_dr."""

from torchrl_dr import registry
from torchrl_dr.envs.cartpole import CartpoleSimulator
from torchrl_dr.envs.gp_env import GPModelEnv
from torchrl_dr.envs.gym_envs import GYM_IDS, SimulatorGymEnv, register_gym_envs
from torchrl_dr.envs.pendulum import PendulumSimulator
from torchrl_dr.envs.planning_env import PlanningSimulatorEnv
from torchrl_dr.envs.reacher import ReacherSimulator
from torchrl_dr.envs.simulator import Simulator, wrap_angle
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
    "wrap_angle",
    "SIMULATORS",
    "GYM_IDS",
]

#: simulator name -> class, a view of :data:`torchrl_dr.registry.SYSTEMS`.
SIMULATORS: dict[str, type[Simulator]] = {name: s.simulator_cls for name, s in registry.SYSTEMS.items()}


def make_simulator(name: str, **params: float) -> Simulator:
    """Builds a simulator (generative model) by name.

    Args:
        name: a registered simulator (:data:`torchrl_dr.registry.SYSTEMS`: ``"pendulum"``,
            ``"cartpole"``, ``"reacher"``).
        **params: physical-constant overrides (knobs), plus ``noise_std``, ``dtype`` and ``start``
            (an explicit start distribution, :class:`StartDistribution` or its mapping form).

    Returns:
        The :class:`Simulator`.

    Raises:
        ValueError: on an unknown name or invalid knob.
    """
    return registry.system(name).simulator_cls(**params)


register_gym_envs()
