"""The paper reproduction: the paper's numbers, which runs stand for which of its rows, and
the tables that set them side by side (``docs/paper.md``).

A report about one agent (the reference agent and its baselines), kept here beside the
agents rather than in the core: the leaderboard ranks entries of any agent and knows
nothing of the paper. May import the core (``cortexmt.leaderboard``, ``cortexmt.metrics``)
and the agents' configurations (``cortexmt.policies``); nothing imports it but its command.
"""
