"""Running a batch: every shot's chunks as tasks on a Dask ``distributed`` cluster (or in this process),
then one assemble task per shot.

Where the tasks run:

- ``client``: a :class:`distributed.Client` the caller made (a TD's own cluster: Kubernetes, SLURM,
  cloud), used as it is;
- ``scheduler``: the address of a running scheduler (``tcp://host:8786``);
- ``local``: a cluster of that many worker processes on this machine (one thread each; with
  ``gpus_per_worker``, worker i sees GPU i only, ``CUDA_VISIBLE_DEVICES=i``, and declares a ``GPU``
  resource that every chunk task asks for, as Dask's documentation describes);
- none of them: the tasks run here, one after another (no scheduler needed).

A chunk task (:func:`warpdeform.batch.tasks.run_chunk`) bakes its clip unless the clip's recorded
fingerprint already matches, so a batch run again after an interruption recomputes only what is missing.
Bad input is a result, not an exception: the chunk reports the one-line reason, its shot fails with it,
and the other shots go on. Any other exception is retried (``retries``); a worker that dies mid-task has
its task rescheduled on another by the scheduler. Nothing partial is visible at an output path: clips
and outputs are written to temporaries and renamed.

Imports ``distributed`` only when a cluster is used (the ``batch`` extra).
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import asdict, dataclass, field

from warpdeform.batch.manifest import Manifest, load_manifest
from warpdeform.batch.plan import DEFAULT_CHUNK_FRAMES, ShotPlan, plan_shot
from warpdeform.batch.tasks import assemble_shot, bind_shot, run_chunk
from warpdeform.errors import InputError

__all__ = ["DEFAULT_RETRIES", "BatchReport", "batch", "local_cluster", "run_farm_task"]

DEFAULT_RETRIES = 2
"""Retries of a chunk task that raised something other than bad input (a worker's death is rescheduled
by the scheduler itself, up to ``distributed.scheduler.allowed-failures``)."""


@dataclass
class BatchReport:
    """What a batch did; :meth:`to_json_dict` is the CLI's ``--json`` object.

    ``shots``: per shot ``name``, ``input``, ``output``, ``status`` (``done``, ``failed``), ``reason`` (a
    failure's one line), ``samples``, ``points``, ``chunks`` (per chunk ``chunk``, ``worker``,
    ``device``, ``seconds``, ``point_samples``, ``skipped``, ``attempts``, ``retries``), ``binding`` (the bind task's
    ``path``, ``seconds``, ``skipped``), ``assemble`` (its worker and seconds)."""

    manifest: str
    scheduler: str
    workers: int
    chunk_frames: int
    shots: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    point_samples: int = 0
    """Points x time samples baked by this run (skipped chunks excluded)."""

    @property
    def failed(self) -> list[dict]:
        return [shot for shot in self.shots if shot["status"] != "done"]

    def summary(self) -> str:
        done = len(self.shots) - len(self.failed)
        chunks = sum(len(s["chunks"]) for s in self.shots)
        skipped = sum(c["skipped"] for s in self.shots for c in s["chunks"])
        rate = self.point_samples / self.seconds if self.seconds > 0 else 0.0
        return (f"batch: {done} of {len(self.shots)} shots done, {chunks} chunks ({skipped} reused) on "
                f"{self.scheduler} in {self.seconds:.2f} s, {rate:,.0f} point-samples/s")

    def to_json_dict(self) -> dict:
        return asdict(self)


def local_cluster(workers: int, *, gpus_per_worker: int = 0):
    """A local ``distributed`` cluster of ``workers`` processes, one thread each (a bake uses its own
    threads); with ``gpus_per_worker`` > 0 worker i sees GPUs ``i * g .. i * g + g - 1`` only and declares
    ``GPU = g``."""
    try:
        from distributed import LocalCluster, Nanny, Scheduler, SpecCluster
    except ImportError:
        raise InputError("--local needs Dask distributed: pip install 'warpdeform[batch]'") from None
    if workers < 1:
        raise InputError(f"--local {workers}: must be at least 1")
    if gpus_per_worker <= 0:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address=None)
    specs = {}
    for i in range(workers):
        visible = ",".join(str(i * gpus_per_worker + g) for g in range(gpus_per_worker))
        specs[f"gpu-{i}"] = {"cls": Nanny, "options": {"nthreads": 1, "env": {"CUDA_VISIBLE_DEVICES": visible},
                                                       "resources": {"GPU": gpus_per_worker}, "host": "127.0.0.1"}}
    scheduler = {"cls": Scheduler, "options": {"host": "127.0.0.1", "dashboard_address": None}}
    return SpecCluster(workers=specs, scheduler=scheduler)


def check_shot_output(shot, *, force: bool) -> None:
    """Refuse a shot's output before any of its tasks run: what the bake refuses
    (:func:`~warpdeform.jobs.common.check_output_path`: extension, the input itself, a folder, a folder
    not writable), or an existing layer that no batch wrote (unless ``force``; a batch's own output is
    replaced, which is how a batch resumes). The output's folder may be missing: the tasks create it.

    Raises:
        InputError: naming the shot and the output.
    """
    from warpdeform.batch.tasks import recorded_batch
    from warpdeform.jobs.common import check_output_path

    try:
        check_output_path(shot.input, shot.output, force=True, folder_may_be_missing=True)
    except InputError as error:
        raise InputError(f"shot {shot.name}: {error}") from None
    if os.path.exists(shot.output) and not force and recorded_batch(shot.output) is None:
        raise InputError(f"shot {shot.name}: {shot.output}: exists and no batch wrote it (use --force to replace it)")


def _plan(manifest: Manifest, chunk_frames: int, only: str | None, force: bool = False
          ) -> tuple[list[ShotPlan], list[dict]]:
    plans, failed = [], []
    for shot in manifest.shots:
        if only is not None and shot.name != only:
            continue
        try:
            check_shot_output(shot, force=force)
            plans.append(plan_shot(shot, chunk_frames))
        except InputError as error:
            failed.append(_shot_record(shot, status="failed", reason=str(error)))
    if only is not None and not plans and not failed:
        raise InputError(f"{os.path.basename(manifest.path)}: no shot named {only!r} "
                         f"(shots: {', '.join(s.name for s in manifest.shots)})")
    return plans, failed


def _shot_record(shot, **values) -> dict:
    return {"name": shot.name, "input": shot.input, "output": shot.output, "status": "done", "reason": "",
            "samples": 0, "points": 0, "chunks": [], "binding": None, "assemble": None, **values}


def batch(
    manifest: Manifest | str | os.PathLike,
    *,
    client=None,
    scheduler: str | None = None,
    local: int | None = None,
    chunk_frames: int | None = None,
    gpus_per_worker: int = 0,
    device: str | None = None,
    retries: int = DEFAULT_RETRIES,
    progress: bool = False,
    only_shot: str | None = None,
    force: bool = False,
) -> BatchReport:
    """Bake every shot of ``manifest`` in chunks (module docstring).

    Args:
        manifest: a :class:`~warpdeform.batch.manifest.Manifest` or the path of its TOML file.
        client: a ``distributed.Client`` to run on (wins over ``scheduler`` and ``local``).
        scheduler: a running scheduler's address.
        local: start a local cluster of this many worker processes.
        chunk_frames: time samples per chunk (default the manifest's ``chunk-frames``, else
            :data:`~warpdeform.batch.plan.DEFAULT_CHUNK_FRAMES`).
        gpus_per_worker: GPUs each worker owns (``local``), and each chunk task asks for one ``GPU``.
        device: Warp device for the tasks (default: ``cuda:0`` on a worker with a GPU, else ``cpu``).
        retries: see :data:`DEFAULT_RETRIES`.
        progress: a progress bar over chunks and shots on stderr.
        only_shot: run this shot only.
        force: replace outputs that exist and were not written by a batch (a batch's own are replaced,
            or reused when they match, always).

    Returns:
        The :class:`BatchReport`; a failed shot is in it with its reason (no exception).

    Raises:
        InputError: a bad manifest or option (before any work).
    """
    started = _time.perf_counter()
    if not isinstance(manifest, Manifest):
        manifest = load_manifest(manifest)
    chunk_frames = chunk_frames or manifest.chunk_frames or DEFAULT_CHUNK_FRAMES
    if chunk_frames < 1:
        raise InputError(f"--chunk-frames {chunk_frames}: must be at least 1")
    if gpus_per_worker < 0:
        raise InputError(f"--gpus-per-worker {gpus_per_worker}: must not be negative")
    plans, failed = _plan(manifest, chunk_frames, only_shot, force)
    owned = None
    try:
        if client is None and scheduler is not None:
            client = owned = _connect(scheduler)
        elif client is None and local is not None:
            cluster = local_cluster(local, gpus_per_worker=gpus_per_worker)
            client = owned = _client(cluster)
        label = "this process" if client is None else str(client.scheduler.address)
        workers = 1 if client is None else len(client.scheduler_info()["workers"])
        report = BatchReport(manifest=manifest.path, scheduler=label, workers=workers, chunk_frames=chunk_frames)
        records = _run(plans, client, device=device, retries=retries, gpu=gpus_per_worker > 0, progress=progress)
    finally:
        if owned is not None:
            cluster = getattr(owned, "cluster", None)
            owned.close()
            if cluster is not None:
                cluster.close()
    by_name = {record["name"]: record for record in [*records, *failed]}
    report.shots = [by_name[shot.name] for shot in manifest.shots if shot.name in by_name]
    report.point_samples = sum(c["point_samples"] for s in report.shots for c in s["chunks"] if not c["skipped"])
    report.seconds = _time.perf_counter() - started
    return report


def _connect(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: pip install 'warpdeform[batch]'") from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError) as error:
        raise InputError(f"--scheduler {address}: cannot connect ({error})") from None


def _client(cluster):
    from distributed import Client

    return Client(cluster)


def _run(plans: list[ShotPlan], client, *, device, retries: int, gpu: bool, progress: bool) -> list[dict]:
    from warpdeform.jobs.common import progress_bar

    total = sum(len(plan.chunks) for plan in plans) + len(plans)
    records = []
    with progress_bar(progress, total, "batch", "task") as bar:
        if client is None:
            for plan in plans:
                try:
                    binding = bind_shot(plan, device)
                    chunks = []
                    for chunk in plan.chunks:
                        chunks.append(run_chunk(plan, chunk.index, device, binding))
                        bar.update(1)
                    records.append(assemble_shot(plan, *chunks, binding=binding))
                except Exception as error:  # a bug or an OS failure: this shot fails, the others go on
                    records.append(_shot_record(plan.shot, status="failed",
                                                reason=f"{type(error).__name__}: {error}".splitlines()[0]))
                bar.update(1)
            return records
        from distributed import as_completed

        resources = {"GPU": 1} if gpu else None
        futures = []
        for plan in plans:
            # The shot's meshes are bound once (a no-op task when the chunks need no binding).
            binding = client.submit(bind_shot, plan, device, key=f"bind-{plan.shot.name}", retries=retries,
                                    resources=resources, pure=False)
            chunk_futures = [client.submit(run_chunk, plan, chunk.index, device, binding, key=f"chunk-{plan.shot.name}-"
                                           f"{chunk.index}-{chunk.fingerprint[:12]}", retries=retries,
                                           resources=resources, pure=False)
                             for chunk in plan.chunks]
            futures += chunk_futures
            futures.append(client.submit(assemble_shot, plan, *chunk_futures, binding=binding,
                                         key=f"assemble-{plan.shot.name}", retries=retries, pure=False))
        shots = {f"assemble-{plan.shot.name}": plan.shot for plan in plans}
        for future in as_completed(futures):
            bar.update(1)
            if future.key in shots:
                try:
                    records.append(future.result())
                except Exception as error:  # a task out of retries (KilledWorker, a bug): its shot fails
                    records.append(_shot_record(shots[future.key], status="failed",
                                                reason=f"{type(error).__name__}: {error}".splitlines()[0]))
    return records


def run_farm_task(manifest: Manifest, shot_name: str, *, chunk: int | None = None, chunk_frames: int | None = None,
                  device: str | None = None, force: bool = False, bind_only: bool = False) -> dict:
    """One task of a farm job (:mod:`warpdeform.batch.openjd`): bind the shot's meshes (``bind_only``), bake
    chunk ``chunk`` of the shot, or, with ``chunk`` None, assemble the shot from the clips its chunk tasks
    wrote. Returns the task's record with ``status`` and a one-line ``summary``.

    Raises:
        InputError: no such shot or chunk; the shot's input is bad (the farm task fails with the line).
    """
    chunk_frames = chunk_frames or manifest.chunk_frames or DEFAULT_CHUNK_FRAMES
    plans, failed = _plan(manifest, chunk_frames, shot_name, force)
    if failed:
        raise InputError(failed[0]["reason"])
    (plan,) = plans
    if bind_only:
        record = bind_shot(plan, device)
        if record["status"] != "done":
            raise InputError(record["reason"])
        record["summary"] = (f"shot {plan.shot.name}: " + ("no binding needed" if record["path"] is None else
                             ("binding reused" if record["skipped"] else f"bound in {record['seconds']:.2f} s")))
        return record
    if chunk is None:
        record = assemble_shot(plan)
        record["summary"] = (f"shot {plan.shot.name}: {record['status']}"
                             + (f" ({record['reason']})" if record["reason"] else f" -> {plan.shot.output}"))
        if record["status"] != "done":
            raise InputError(f"shot {plan.shot.name}: {record['reason']}")
        return record
    if not 0 <= chunk < len(plan.chunks):
        raise InputError(f"--chunk {chunk}: shot {plan.shot.name} has chunks 0-{len(plan.chunks) - 1}")
    record = run_chunk(plan, chunk, device)
    if record["status"] != "done":
        raise InputError(record["reason"])
    record["summary"] = (f"shot {plan.shot.name} chunk {chunk}: "
                         + ("reused (fingerprint matches)" if record["skipped"] else f"baked in {record['seconds']:.2f} s"))
    return record
