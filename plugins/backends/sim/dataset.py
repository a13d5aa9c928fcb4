"""The dataset format's old address: it is :mod:`rodexp.data` (the core's one data module).

Kept so that scripts written against ``rodexp.plugins.backends.sim.dataset`` keep working;
nothing in rodexp imports it. New code: ``from rodexp.data import load_dataset``.
"""

from rodexp.data import (  # noqa: F401 - re-exported
    FORMAT,
    FORMAT_VERSION,
    DatasetError,
    arrays_sha256,
    load_dataset,
    save_dataset,
)

__all__ = ["FORMAT", "FORMAT_VERSION", "DatasetError", "arrays_sha256", "save_dataset",
           "load_dataset"]
