"""An agent of a user's own, in a folder of its own and installed nowhere: what
``cortexmt-eval --agent my_agent:ZeroAgent --agent-path tests/data/outside_agent`` scores."""

import numpy as np

from cortexmt.agents import Agent


class ZeroAgent(Agent):
    """Zero actions from proprioception alone: no pixels rendered, nothing to load."""

    needs_pixels = False

    def __init__(self, checkpoint=None):
        self.checkpoint = checkpoint

    def reset(self, task, seeds, simulators=None):
        pass

    def act(self, observations):
        return np.zeros((len(observations["proprio"]), 30))
