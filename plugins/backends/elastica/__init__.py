"""A second rod physics: a dynamic planar Cosserat rod (PyElastica) in the sim's grippers.

``backend.py`` is the ``elastica`` backend plugin, ``rod.py`` the rod and its time loop
(``_fused.py`` the compiled loop around PyElastica's kernels), ``analytic.py`` the closed-form
elastica shapes the two physics are checked against. PyElastica (and numba) are imported only
when a rod is built.
"""

from .backend import ElasticaBackend, ElasticaBackendConfig

__all__ = ["ElasticaBackend", "ElasticaBackendConfig"]
