"""Package data: the agent YAMLs (``agent/drivedpo_agent*.yaml``), NAVSIM's Hydra config group ``agent``.

The Hydra search-path plugin ``hydra_plugins/drivedpo_searchpath`` appends ``pkg://navsim_drivedpo.agent.configs``
to every Hydra application's search path, so NAVSIM's scripts resolve ``agent=drivedpo_agent`` with this package
installed. Without Hydra: :func:`navsim_drivedpo.agent.shipped_agent_yaml`.
"""
