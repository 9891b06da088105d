"""One agent end to end and a mission of agents.

- ``agent``: :class:`AgentPipeline`, one recording to a local map;
- ``local_map``: :class:`LocalMap`, one agent's local map (what the agent pipeline produces, a
  session stores and the mission fuses);
- ``session``: the session folder that stores a local map (docs/session_format.md);
- ``mission``: :class:`MissionPipeline`, the agents' local maps matched, registered,
  optimised in one pose graph and fused into a global map.
"""
