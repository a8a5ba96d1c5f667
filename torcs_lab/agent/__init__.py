"""DDPG (paper sections 2-3): networks, replay buffer, exploration noise, observation builder.

Public API::

    from torcs_lab.agent import DDPGAgent, ObservationBuilder, resolve_device

The agent's config is the run config's ``AgentConfig`` (``torcs_lab.common.config``).
"""

from torcs_lab.agent.ddpg import DDPGAgent, resolve_device
from torcs_lab.agent.observation import ObservationBuilder

__all__ = ["DDPGAgent", "ObservationBuilder", "resolve_device"]
