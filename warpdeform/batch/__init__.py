"""Batch bakes: many shots, split into frame chunks, on a Dask cluster or a farm (issue 15).

Beside the data's path, like ``quality`` and ``pictures``: it runs the ``bake`` job of
:mod:`warpdeform.jobs` per shot. :mod:`~warpdeform.batch.manifest` reads and validates the manifest
(TOML), :mod:`~warpdeform.batch.plan` splits shots into chunks, :mod:`~warpdeform.batch.tasks` holds the
bind, chunk and assemble tasks, :mod:`~warpdeform.batch.run` runs them (:func:`batch`; ``distributed``
is imported only when a cluster is used) and :mod:`~warpdeform.batch.openjd` writes farm templates.
"""

from warpdeform.batch.manifest import JOINT_KEYS, SHOT_KEYS, Manifest, Shot, load_manifest, manifest_from_dict
from warpdeform.batch.plan import DEFAULT_CHUNK_FRAMES, ChunkPlan, ShotPlan, plan_shot
from warpdeform.batch.run import BatchReport, batch, local_cluster

__all__ = [
    "DEFAULT_CHUNK_FRAMES",
    "JOINT_KEYS",
    "SHOT_KEYS",
    "BatchReport",
    "ChunkPlan",
    "Manifest",
    "Shot",
    "ShotPlan",
    "batch",
    "load_manifest",
    "local_cluster",
    "manifest_from_dict",
    "plan_shot",
]
