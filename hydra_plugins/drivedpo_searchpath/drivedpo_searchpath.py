"""Hydra search-path plugin: NAVSIM's scripts find the shipped agent YAMLs as ``agent=drivedpo_agent`` /
``agent=drivedpo_agent_light`` with no file copied into the NAVSIM checkout.

Hydra imports every module of the ``hydra_plugins`` namespace package when an application starts (plugin
discovery) and calls :meth:`manipulate_search_path` of each ``SearchPathPlugin`` subclass; this one appends the
package-data folder ``navsim_drivedpo/agent/configs`` (whose ``agent/`` folder is the config group).
"""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

PROVIDER = "navsim-drivedpo"
SEARCH_PATH = "pkg://navsim_drivedpo.agent.configs"


class DriveDPOSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider=PROVIDER, path=SEARCH_PATH)
