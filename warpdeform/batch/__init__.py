"""Batch bakes: many shots, split into frame chunks, on a Dask cluster or a farm (issue 15).

Beside the data's path, like ``quality`` and ``pictures``: it runs the ``bake`` job of
:mod:`warpdeform.jobs` per shot. This package imports no scheduler; :mod:`warpdeform.batch.manifest`
reads and validates the manifest (TOML) the ``warpdeform batch`` command takes.
"""

from warpdeform.batch.manifest import JOINT_KEYS, SHOT_KEYS, Manifest, Shot, load_manifest, manifest_from_dict

__all__ = ["JOINT_KEYS", "SHOT_KEYS", "Manifest", "Shot", "load_manifest", "manifest_from_dict"]
