"""Open Job Description job templates for a batch, so a render farm that runs OpenJD runs the same chunks.

:func:`openjd_template` builds a ``jobtemplate-2023-09`` template with, per shot, a ``Bind <shot>`` step
when its meshes are bound (``--bind-only``: once, before any chunk), a ``Bake <shot>`` step depending on
it whose task parameter ``Chunk`` ranges over the shot's chunks (each task runs ``warpdeform batch
MANIFEST --shot NAME --chunk K``, which bakes that chunk's clip, skipping it when its fingerprint
matches) and an ``Assemble <shot>`` step depending on that (``--shot NAME --assemble`` stitches the clips into the shot's
output). The manifest is the job parameter ``Manifest`` (PATH, so a farm's path mapping applies); OpenJD
refuses an absolute default, so :func:`write_openjd` also writes ``params.json`` holding it:

    openjd run DIR/template.json --step "Assemble <shot>" --run-dependencies -p file://DIR/params.json

Validated with ``openjd-model`` (:func:`openjd.model.decode_job_template`) before it is written;
``openjd-model`` is imported only here (the ``batch`` extra).
"""

from __future__ import annotations

import json
import os
import sys

from warpdeform.batch.manifest import Manifest
from warpdeform.batch.plan import ShotPlan
from warpdeform.errors import InputError
from warpdeform.files import atomic_output

__all__ = ["SPECIFICATION", "openjd_template", "validate_template", "write_openjd"]

SPECIFICATION = "jobtemplate-2023-09"


def _command(python: str, manifest_arg: str, shot: str, chunk_frames: int, extra: list[str]) -> dict:
    return {"command": python,
            "args": ["-m", "warpdeform", "batch", manifest_arg, "--shot", shot, "--chunk-frames", str(chunk_frames),
                     *extra, "--quiet"]}


def openjd_template(manifest: Manifest, plans: list[ShotPlan], chunk_frames: int, *, python: str | None = None) -> dict:
    """The job template (a dict, JSON-ready) of ``plans`` (module docstring).

    Args:
        manifest: the loaded manifest (its name names the job).
        plans: the shots to run, planned with ``chunk_frames``.
        chunk_frames: time samples per chunk (passed to every task, so they chunk as planned).
        python: the interpreter the tasks run warpdeform with (default: this one, ``sys.executable``).
    """
    python = python or sys.executable
    steps = []
    for plan in plans:
        name = plan.shot.name
        count = len(plan.chunks)
        bake = {
            "name": f"Bake {name}",
            "description": f"{plan.shot.input} -> {plan.shot.output}: {len(plan.times)} time samples in {count} chunks",
            "parameterSpace": {"taskParameterDefinitions": [
                {"name": "Chunk", "type": "INT", "range": f"0-{count - 1}" if count > 1 else "0"}]},
            "script": {"actions": {"onRun": _command(python, "{{Param.Manifest}}", name, chunk_frames,
                                                      ["--chunk", "{{Task.Param.Chunk}}"])}},
        }
        if plan.bind_mode is not None:
            # One task binds the meshes before the chunks start, instead of every chunk task racing to.
            steps.append({
                "name": f"Bind {name}",
                "description": f"bind {plan.shot.input} once ({plan.bind_mode}) for every chunk",
                "script": {"actions": {"onRun": _command(python, "{{Param.Manifest}}", name, chunk_frames, ["--bind-only"])}},
            })
            bake["dependencies"] = [{"dependsOn": f"Bind {name}"}]
        steps.append(bake)
        steps.append({
            "name": f"Assemble {name}",
            "dependencies": [{"dependsOn": f"Bake {name}"}],
            "script": {"actions": {"onRun": _command(python, "{{Param.Manifest}}", name, chunk_frames, ["--assemble"])}},
        })
    return {
        "specificationVersion": SPECIFICATION,
        "name": f"warpdeform batch {os.path.basename(manifest.path)}",
        "parameterDefinitions": [{"name": "Manifest", "type": "PATH", "objectType": "FILE", "dataFlow": "IN",
                                  "description": "the warpdeform batch manifest (TOML)"}],
        "steps": steps,
    }


def validate_template(template: dict) -> None:
    """Decode ``template`` with openjd-model; raises :class:`InputError` with its first complaint."""
    try:
        from openjd.model import DecodeValidationError, decode_job_template
    except ImportError:
        raise InputError("--emit-openjd needs openjd-model: pip install 'warpdeform[batch]'") from None
    try:
        decode_job_template(template=template)
    except DecodeValidationError as error:  # a bug here, not the user's input: say what openjd-model said
        first = str(error).strip().splitlines()
        raise InputError(f"the OpenJD template does not validate ({first[0] if first else error})") from None


def write_openjd(manifest: Manifest, plans: list[ShotPlan], chunk_frames: int, folder: str, *,
                 python: str | None = None) -> dict:
    """Validate and write ``template.json`` and ``params.json`` (the manifest's path) into ``folder``
    (created if missing), each atomically. Returns ``{"template": path, "params": path, "steps": n}``."""
    template = openjd_template(manifest, plans, chunk_frames, python=python)
    validate_template(template)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as error:
        raise InputError(f"{folder}: cannot create the template folder ({error.strerror})") from None
    paths = {}
    for name, data in (("template", template), ("params", {"Manifest": manifest.path})):
        path = os.path.join(os.path.abspath(folder), f"{name}.json")
        with atomic_output(path) as temporary:
            with open(temporary, "w", encoding="utf-8") as stream:
                json.dump(data, stream, indent=2)
                stream.write("\n")
        paths[name] = path
    return {**paths, "steps": len(template["steps"])}
