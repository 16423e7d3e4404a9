"""Baked points before / after: the current code against a base revision, on every input and method.

For every shared asset (``*.usdz`` in ``--assets``, default ``$WARPDEFORM_ASSETS``, else
``../shared/assets`` beside the checkout), every packaged example (``usd_examples/*.usda`` of this
checkout) and every method, it bakes with the base revision and with the current code, each in a
subprocess through the CLI::

    python -m warpdeform bake INPUT -o OUT.usdc --method M --force --quiet [--device D]

The base is installed into a temporary folder (``base_revision.py``: git worktree + pip install
--target) and imported through ``PYTHONPATH``; the current code is this interpreter's install. Both run
from a temporary folder with ``PYTHONSAFEPATH=1`` so the checkout's ``warpdeform/`` source folder
cannot shadow either install. Both outputs go to the same folder (so their relative sublayer paths
match) and are then read back with ``Sdf`` and compared spec by spec:

- every float-valued attribute (``points``, ``extent``, ``normals`` / ``primvars:normals``), for its
  default and every authored time sample: the largest absolute difference, relative to the bounding-box
  diagonal of the base's points of that prim at that time (a SkelRoot's ``extent``: its own diagonal;
  normals are unit vectors and are reported absolute), and how many values (points) are exactly equal;
- everything else in the layer (prim specs, other attributes and their metadata, relationship targets,
  layer metadata) must be identical; a missing or extra spec or time sample is a difference.
- an indexed primvar (``primvars:normals`` with an array default on ``primvars:normals:indices``, as
  bakes write faceVarying normals since the twenty-seventh stop) is compared flattened, value per
  corner, so an indexed output compares with a flat one as a consumer reads both; the ``:indices``
  specs themselves (values or blocks) are not compared.

A bake that fails in both versions with the same exit status counts as equal (reported as such); one
that fails in only one version, or with different statuses, is a difference.

Exit status: 0 when every compared value is exactly equal, except for methods named by ``--allow``,
whose differences are reported and accepted up to their limit; 1 when any difference is found; 2 when
the comparison cannot run (bad options, no inputs, the base does not install, the current code does
not import).

    python bench/check_behaviour.py [--base issue8-start] [--current REV] [--methods attach,lbs,dqs] [--json]
        [--allow dqs[=REL]] [--allow-relative 1e-6] [--assets DIR] [--no-examples] [--device cpu]
        [--jobs N] [--import-retries N] [--keep] [INPUT ...]

``--current REV`` installs REV the same way as the current side (e.g. a commit, while the working tree
holds others' unfinished edits); the examples are then REV's. ``--allow dqs`` accepts dqs differences up to ``--allow-relative`` (default 1e-6 of the diagonal);
``--allow dqs=1e-4`` sets that method's own limit; ``--allow all`` applies to every method (e.g. where
host math moved to a library). INPUT arguments replace the default list of inputs.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import glob
import json
import math
import os
import shutil
import signal
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from base_revision import (
    DEFAULT_BASE,
    REPO,
    BaseRevision,
    current_env,
    default_assets_folder,
    open_side,
    probe_import,
    run_retrying,
    scratch_dir,
)

METHODS = ("attach", "lbs", "dqs")
NORMAL_NAMES = ("normals", "primvars:normals")


# -- inputs --------------------------------------------------------------------------------------


def collect_inputs(args, root: str) -> list[str]:
    if args.inputs:
        return [os.path.abspath(p) for p in args.inputs]
    inputs = []
    if args.assets and os.path.isdir(args.assets):
        inputs += sorted(glob.glob(os.path.join(args.assets, "*.usdz")))
    elif args.assets:
        print(f"# no shared assets: {args.assets} is not a folder", file=sys.stderr)
    if not args.no_examples:
        inputs += sorted(glob.glob(os.path.join(root, "usd_examples", "*.usda")))
    return inputs


# -- baking ---------------------------------------------------------------------------------------


def bake(env: dict, cwd: str, source: str, output: str, method: str, device: str,
         import_retries: int = 0, wait: float = 30.0, log=None) -> dict:
    """One CLI bake in a subprocess (retried if the code looks caught mid-edit, see run_retrying)."""
    command = [sys.executable, "-m", "warpdeform", "bake", source, "-o", output, "--method", method,
               "--force", "--quiet", "--device", device]
    result, seconds, retried = run_retrying(command, env=env, cwd=cwd, import_retries=import_retries, wait=wait,
                                            log=log, label=f"{os.path.basename(source)} {method}")
    lines = result.stderr.strip().splitlines()
    error = lines[-1] if result.returncode and lines else None
    if result.returncode < 0:  # no Python traceback: the process died (a crash in native code)
        try:
            error = f"killed by signal {-result.returncode} ({signal.Signals(-result.returncode).name})"
        except ValueError:
            error = f"killed by signal {-result.returncode}"
    return {"rc": result.returncode, "seconds": seconds, "error": error, "retried": retried, "output": output}


# -- reading and comparing layers ---------------------------------------------------------------------


def _plain(value):
    """A value as something comparable with == and printable (Vt arrays to lists)."""
    if hasattr(value, "__len__") and not isinstance(value, str | bytes | dict):
        try:
            return [_plain(v) for v in value]
        except TypeError:
            pass
    return value


def read_layer(path: str) -> dict:
    """Specs of one layer: layer metadata, prim specs, attributes (default + samples + info), relationships."""
    import numpy as np
    from pxr import Sdf

    layer = Sdf.Layer.OpenAsAnonymous(path)
    if layer is None:
        raise RuntimeError(f"{path}: cannot open the layer")
    root = layer.pseudoRoot
    metadata = {"subLayerPaths": repr(list(layer.subLayerPaths)),
                "subLayerOffsets": repr([(o.offset, o.scale) for o in layer.subLayerOffsets])}
    for key in root.ListInfoKeys():
        if key not in ("subLayers", "subLayerOffsets"):
            try:
                metadata[key] = repr(root.GetInfo(key))
            except Exception as error:
                metadata[key] = f"<{error}>"
    content = {
        "metadata": dict(sorted(metadata.items())),
        "prims": {}, "attributes": {}, "relationships": {},
    }
    paths = []
    layer.Traverse(Sdf.Path.absoluteRootPath, paths.append)
    for spec_path in paths:
        spec = layer.GetObjectAtPath(spec_path)
        key = str(spec_path)
        if isinstance(spec, Sdf.PrimSpec):
            content["prims"][key] = {"specifier": str(spec.specifier), "typeName": spec.typeName}
        elif isinstance(spec, Sdf.AttributeSpec):
            info = {k: repr(spec.GetInfo(k)) for k in sorted(spec.ListInfoKeys()) if k not in ("default", "timeSamples")}
            values = {}
            if spec.HasDefaultValue():
                values["default"] = spec.default
            for t in layer.ListTimeSamplesForPath(spec_path):
                values[float(t)] = layer.QueryTimeSample(spec_path, t)
            arrays = {}
            for t, value in values.items():
                try:
                    array = np.asarray(value)
                except Exception:
                    array = None
                if array is not None and array.dtype.kind == "f" and array.size:
                    arrays[t] = array.astype(np.float64).reshape(len(array), -1)
                else:
                    arrays[t] = None
            content["attributes"][key] = {"prim": str(spec_path.GetPrimPath()), "name": spec.name, "info": info,
                                          "values": values, "arrays": arrays}
        elif isinstance(spec, Sdf.RelationshipSpec):
            targets = spec.targetPathList
            content["relationships"][key] = {
                "explicit": targets.isExplicit,
                "targets": [str(p) for p in targets.explicitItems] + [f"+{p}" for p in targets.prependedItems]
                + [f"+{p}" for p in targets.appendedItems] + [f"-{p}" for p in targets.deletedItems],
            }
    _flatten_indexed(content)
    return content


def _flatten_indexed(content: dict) -> None:
    """Indexed primvars' values as their corners' (``value[indices]``, as ``ComputeFlattened`` reads them),
    the ``:indices`` specs dropped: an indexed layer then compares with a flat one value for value."""
    import numpy as np

    attributes = content["attributes"]
    for key in [k for k in attributes if k.endswith(":indices")]:
        spec = attributes.pop(key)
        values = attributes.get(key[: -len(":indices")])
        default = spec["values"].get("default")
        try:
            indices = np.asarray(default, dtype=np.int64) if default is not None else None
        except (TypeError, ValueError):  # a value block: the values are flat
            indices = None
        if values is None or indices is None or indices.ndim != 1:
            continue
        for t, array in values["arrays"].items():
            if array is not None:
                values["arrays"][t] = array[indices] if len(indices) and indices.max() < len(array) else None


def _diagonal(points) -> float:
    import numpy as np

    finite = points[np.isfinite(points).all(axis=1)]
    if not len(finite):
        return 0.0
    return float(np.linalg.norm(finite.max(axis=0) - finite.min(axis=0)))


def compare_layers(base: dict, current: dict) -> tuple[list[dict], list[str]]:
    """Per numeric attribute a record of differences; plus a list of structural differences."""
    import numpy as np

    structural = []
    if base["metadata"] != current["metadata"]:
        for key in sorted(set(base["metadata"]) | set(current["metadata"])):
            if base["metadata"].get(key) != current["metadata"].get(key):
                structural.append(f"layer metadata {key}: {base['metadata'].get(key)} -> {current['metadata'].get(key)}")
    for kind in ("prims", "relationships"):
        for key in sorted(set(base[kind]) | set(current[kind])):
            if base[kind].get(key) != current[kind].get(key):
                structural.append(f"{kind[:-1]} {key}: {base[kind].get(key)} -> {current[kind].get(key)}")

    records = []
    for key in sorted(set(base["attributes"]) | set(current["attributes"])):
        a, b = base["attributes"].get(key), current["attributes"].get(key)
        if a is None or b is None:
            structural.append(f"attribute {key}: only in the {'current' if a is None else 'base'} output")
            continue
        if a["info"] != b["info"]:
            structural.append(f"attribute {key} metadata: {a['info']} -> {b['info']}")
        if set(a["values"]) != set(b["values"]):
            only_base = sorted(set(a["values"]) - set(b["values"]), key=str)
            only_current = sorted(set(b["values"]) - set(a["values"]), key=str)
            structural.append(f"attribute {key} samples differ: only base {only_base[:5]}, only current {only_current[:5]}")
        numeric = any(v is not None for v in a["arrays"].values())
        if not numeric:
            for t in set(a["values"]) & set(b["values"]):
                if _plain(a["values"][t]) != _plain(b["values"][t]) and repr(a["values"][t]) != repr(b["values"][t]):
                    structural.append(f"attribute {key} at {t}: {a['values'][t]!r:.80} -> {b['values'][t]!r:.80}")
            continue
        is_normal = a["name"] in NORMAL_NAMES
        points_key = f"{a['prim']}.points"
        record = {"prim": a["prim"], "attribute": a["name"], "samples": 0, "values": 0, "equal": 0,
                  "max_abs": 0.0, "max_rel": 0.0, "relative_to": "abs" if is_normal else "diagonal"}
        for t in sorted(set(a["arrays"]) & set(b["arrays"]), key=str):
            x, y = a["arrays"][t], b["arrays"][t]
            if x is None or y is None or x.shape != y.shape:
                structural.append(f"attribute {key} at {t}: shape {None if x is None else x.shape} -> "
                                  f"{None if y is None else y.shape}")
                continue
            record["samples"] += 1
            record["values"] += len(x)
            same = (x == y) | (np.isnan(x) & np.isnan(y))
            record["equal"] += int(same.all(axis=1).sum())
            diff = np.where(same, 0.0, np.abs(x - y))
            diff = np.where(np.isnan(diff), np.inf, diff)
            worst = float(diff.max()) if diff.size else 0.0
            if is_normal:
                scale = 1.0
            else:
                reference = base["attributes"].get(points_key, {}).get("arrays", {}).get(t)
                if reference is None:  # a SkelRoot's extent: its own size
                    reference = x
                scale = _diagonal(reference) or 1.0
            record["max_abs"] = max(record["max_abs"], worst)
            record["max_rel"] = max(record["max_rel"], worst / scale)
        records.append(record)
    return records, structural


# -- one case ------------------------------------------------------------------------------------------


def compare_case(name: str, method: str, base_run: dict, current_run: dict) -> dict:
    case = {"input": name, "method": method, "base": {k: v for k, v in base_run.items() if k != "output"},
            "current": {k: v for k, v in current_run.items() if k != "output"}, "attributes": [], "structural": []}
    if base_run["rc"] or current_run["rc"]:
        if base_run["rc"] == current_run["rc"]:
            case["status"] = "both-failed"
            case["max_rel"] = 0.0
        else:
            case["status"] = "different"
            case["max_rel"] = math.inf
            case["structural"].append(f"exit status {base_run['rc']} -> {current_run['rc']}")
        return case
    try:
        records, structural = compare_layers(read_layer(base_run["output"]), read_layer(current_run["output"]))
    except Exception as error:
        case["status"] = "different"
        case["max_rel"] = math.inf
        case["structural"].append(f"cannot compare: {error}")
        return case
    case["attributes"], case["structural"] = records, structural
    case["max_rel"] = max((r["max_rel"] for r in records), default=0.0)
    if structural:
        case["max_rel"] = math.inf
    case["status"] = "equal" if case["max_rel"] == 0.0 and all(r["equal"] == r["values"] for r in records) else "different"
    return case


def judge(case: dict, allowed: dict[str, float]) -> str:
    """equal | both-failed | within (allowed difference) | DIFFERENT."""
    if case["status"] in ("equal", "both-failed"):
        return case["status"]
    limit = allowed.get(case["method"], allowed.get("all"))
    if limit is not None and not case["structural"] and case["max_rel"] <= limit:
        return "within"
    return "DIFFERENT"


# -- output --------------------------------------------------------------------------------------------


def _fmt(value: float) -> str:
    return "0" if value == 0 else ("inf" if math.isinf(value) else f"{value:.3g}")


def print_case(case: dict) -> None:
    base, current = case["base"], case["current"]
    head = (f"{case['input']} {case['method']}: {case['verdict']}  "
            f"(bake {base['seconds']:.1f} s base, {current['seconds']:.1f} s current"
            + (f", current retried {current['retried']}x" if current.get("retried") else "") + ")")
    print(head)
    if case["status"] == "both-failed":
        print(f"    both exit {base['rc']}: base: {base['error']} | current: {current['error']}")
    for line in case["structural"]:
        print(f"    {line}")
    if case["status"] == "different" and (base["rc"] or current["rc"]):
        print(f"    base: {base['error']} | current: {current['error']}")
    by_prim: dict[str, list[dict]] = {}
    for record in case["attributes"]:
        by_prim.setdefault(record["prim"], []).append(record)
    for prim, records in by_prim.items():
        parts = []
        for r in records:
            measure = "max|d|" if r["relative_to"] == "abs" else "max|d|/diag"
            value = r["max_abs"] if r["relative_to"] == "abs" else r["max_rel"]
            parts.append(f"{r['attribute']} {measure} {_fmt(value)}, equal {r['equal']}/{r['values']}")
        samples = max(r["samples"] for r in records)
        print(f"    {prim} ({samples} samples): " + "; ".join(parts))


def _json_safe(value):
    """inf / nan as strings, anything else not JSON as its str."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def parse_allow(values: list[str], default: float, methods) -> dict[str, float]:
    allowed = {}
    for value in values:
        for item in filter(None, (v.strip() for v in value.split(","))):
            method, _, limit = item.partition("=")
            if method not in (*methods, "all"):
                raise SystemExit(f"check_behaviour.py: --allow {item}: not a method ({', '.join(methods)}, all)")
            allowed[method] = float(limit) if limit else default
    return allowed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("inputs", nargs="*", metavar="INPUT", help="inputs to bake (default: shared assets + examples)")
    parser.add_argument("--base", default=DEFAULT_BASE, help=f"revision to compare against (default {DEFAULT_BASE})")
    parser.add_argument("--current", default=None, metavar="REV",
                        help="install REV as the current side too (default: the working tree as installed here)")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma list (default attach,lbs,dqs)")
    parser.add_argument("--allow", action="append", default=[], metavar="METHOD[=REL]",
                        help="accept this method's differences up to REL of the diagonal (default --allow-relative); "
                        "comma list or repeated; 'all' for every method")
    parser.add_argument("--allow-relative", type=float, default=1e-6, metavar="REL",
                        help="limit for --allow entries without their own (default 1e-6)")
    parser.add_argument("--assets", default=default_assets_folder(),
                        help="folder of shared *.usdz assets (default $WARPDEFORM_ASSETS, else ../shared/assets)")
    parser.add_argument("--no-examples", action="store_true", help="skip the packaged usd_examples/*.usda")
    parser.add_argument("--device", default="cpu", help="Warp device for both bakes (default cpu)")
    parser.add_argument("--jobs", type=int, default=1, help="bakes run at once (default 1)")
    parser.add_argument("--import-retries", type=int, default=2, metavar="N",
                        help="retry a current bake that fails with an ImportError-like error (code caught "
                        "mid-edit) N times, 30 s apart (default 2)")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    parser.add_argument("--keep", action="store_true", help="keep the base worktree, install and outputs")
    args = parser.parse_args()
    methods = [m for m in args.methods.split(",") if m]
    if not methods or any(m not in METHODS for m in methods):
        parser.error(f"--methods: choose from {', '.join(METHODS)}")
    allowed = parse_allow(args.allow, args.allow_relative, METHODS)
    log = (lambda message: print(message, file=sys.stderr, flush=True)) if args.json else \
        (lambda message: print(message, flush=True))

    work = scratch_dir("warpdeform-check-")
    retries = args.import_retries if args.current is None else 0
    try:
        if args.current is None:  # fail fast (before installing the base) if the working tree does not import
            try:
                found = probe_import(current_env(), work)
            except RuntimeError as error:
                print(f"check_behaviour.py: current code: {error}", file=sys.stderr)
                return 2
            if os.path.abspath(found["kernels"]).startswith(os.path.join(REPO, "warpdeform") + os.sep):
                print("check_behaviour.py: warning: current kernels come from inside warpdeform/", file=sys.stderr)
        with contextlib.ExitStack() as stack:
            base = stack.enter_context(BaseRevision(args.base, keep=args.keep, log=log))
            current = stack.enter_context(open_side(args.current, keep=args.keep, log=log))
            inputs = collect_inputs(args, current.root)
            if not inputs:
                print("check_behaviour.py: no inputs (no shared assets and no examples)", file=sys.stderr)
                return 2
            log(f"# base: {base.description}; current: {current.description}; device {args.device}")
            log(f"# {len(inputs)} inputs x {len(methods)} methods; allowed: "
                + (", ".join(f"{m} <= {v:g}" for m, v in allowed.items()) or "none (all must be equal)"))
            jobs = []
            for number, source in enumerate(inputs):
                stem = f"{number:02d}_{os.path.splitext(os.path.basename(source))[0]}"
                for method in methods:
                    for side, env in (("base", base.env()), ("current", current.env())):
                        output = os.path.join(work, f"{stem}.{method}.{side}.usdc")
                        jobs.append(((source, method, side), env, output))
            runs = {}
            with concurrent.futures.ThreadPoolExecutor(max(1, args.jobs)) as pool:
                futures = {key: pool.submit(bake, env, work, key[0], output, key[1], args.device,
                                            retries if key[2] == "current" else 0, 30.0, log)
                           for key, env, output in jobs}
                cases = []
                for source in inputs:
                    for method in methods:
                        for side in ("base", "current"):
                            runs[(source, method, side)] = futures[(source, method, side)].result()
                        name = os.path.basename(source)
                        case = compare_case(name, method, runs[(source, method, "base")],
                                            runs[(source, method, "current")])
                        case["verdict"] = judge(case, allowed)
                        cases.append(case)
                        if not args.json:
                            print_case(case)
                            sys.stdout.flush()
            if args.keep:
                log(f"# kept the outputs in {work}")
    except RuntimeError as error:
        print(f"check_behaviour.py: {error}", file=sys.stderr)
        return 2
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    counts = {}
    for case in cases:
        counts[case["verdict"]] = counts.get(case["verdict"], 0) + 1
    failed = counts.get("DIFFERENT", 0)
    if args.json:
        document = {"base": base.description, "current": current.description, "device": args.device,
                    "allowed": allowed, "counts": counts, "ok": not failed, "cases": cases}
        print(json.dumps(_json_safe(document), indent=1))
    else:
        print("# summary: " + ", ".join(f"{n} {verdict}" for verdict, n in sorted(counts.items()))
              + f" of {len(cases)} cases -> {'OK' if not failed else 'DIFFERENCES FOUND'}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
