"""Scale-out on Ray: the only package that imports Ray (docs/scale-out.md).

`runtime` starts a local Ray instance or joins the cluster the settings name, and hands out a pool that
maps functions over items with results in submission order; without Ray (the ``distributed`` extra not
installed) the same pool runs everything in-process, so callers have one code path. `replicas` holds one
actor per database replica for executing plans concurrently. Cleaning and the optimizer call through
here and never import Ray themselves.
"""

from rlqopt.connectors.scaleout.runtime import Pool, Task, local_pool, pool, ray_available

__all__ = ["Pool", "Task", "local_pool", "pool", "ray_available"]
