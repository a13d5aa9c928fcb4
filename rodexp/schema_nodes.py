"""Plugin schema nodes for Hydra's ConfigStore, built when Hydra first loads them.

A job selects one option per plugin group, so building every plugin's node at start-up
imported every plugin module (the elastica backend, SciPy's optimizer, ...: about 1 s of
CPU per job). :class:`LazyConfigNode` is stored instead; its ``node`` is made on first
access from the plugin's ``Config`` dataclass (:func:`schema_node`).

Hydra's ``ConfigStore.load`` shallow-copies the stored entry (``__copy__``: a plain node
sharing the built one) and gives the copy a deep copy of ``node``: an entry builds its node
once (Hydra may compose from a deep copy of the store, whose entries then build their own).

The class is defined at module level so that the ConfigStore, which Hydra's joblib, Ray and
submitit launchers pickle with the rest of its global state, pickles by reference with any
pickler (the launchers use cloudpickle, which would also take a class defined in a
function, by value).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

from hydra.core.config_store import ConfigNode

from rodexp import registry

__all__ = ["LazyConfigNode", "schema_node"]


def schema_node(kind: str, name: str) -> dict[str, Any]:
    """The plain node of one plugin: ``name`` plus its ``Config`` dataclass's defaults
    (nested blocks included). A plugin that cannot be loaded gets ``{name}`` only, with a
    warning; the job then fails at validation with the loader's error."""
    node: dict[str, Any] = {"name": name}
    try:
        schema = registry.config_schema(kind, name)
    except registry.RegistryError as exc:
        print(f"[rodexp] warning: {exc}", file=sys.stderr)
        return node
    if schema is not None:
        node.update(dataclasses.asdict(schema()))  # 1 ms for all, OmegaConf.structured: 100
    return node


class LazyConfigNode(ConfigNode):
    """A ``ConfigNode`` (name ``<plugin>.yaml`` in ``group``) whose ``node`` is
    :func:`schema_node` of (``kind``, ``plugin``), made on first access."""

    def __init__(self, kind: str, plugin: str, group: str) -> None:  # noqa: D107
        self.__dict__.update(name=f"{plugin}.yaml", group=group, package=None,
                             provider="rodexp", _kind=kind, _plugin=plugin, _node=None)

    @property  # type: ignore[override]
    def node(self) -> Any:
        if self.__dict__["_node"] is None:
            from omegaconf import OmegaConf

            self.__dict__["_node"] = OmegaConf.create(
                schema_node(self.__dict__["_kind"], self.__dict__["_plugin"]))
        return self.__dict__["_node"]

    @node.setter
    def node(self, value: Any) -> None:
        self.__dict__["_node"] = value

    def __copy__(self) -> ConfigNode:
        """What ``ConfigStore.load`` copies: a plain ``ConfigNode`` sharing the built node
        (``load`` then gives the copy a deep copy of it), so that this entry builds its
        node once."""
        return ConfigNode(name=self.name, node=self.node, group=self.group,
                          package=self.package, provider=self.provider)
