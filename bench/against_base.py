"""Bench ratios current / base in one run: each revision's own bench script, interleaved.

The base revision is installed into a temporary folder (``base_revision.py``: git worktree + pip
install --target). Each round runs, for every chosen bench, the base's ``bench/bench_NAME.py`` (from
the base worktree, importing the base install) and this checkout's (importing the current install),
one after the other, in alternating order (base first in rounds 1, 3, ...; current first in 2, 4, ...)
so that drift of the machine falls on both sides alike. Each script run does its own warm-up and
repeats and prints ``name.metric value`` lines; per ``*.ms`` metric present in both, the figure is the
median over rounds of each side, and the ratio is current / base (< 1: the current code is faster),
with the range of the per-round ratios (each round's pair ran back to back).

Rows marked ``peer`` time the same USD code on both sides (``UsdSkel`` skinning / BakeSkinning): their
ratio is the noise floor of the run. ``geomean`` lines summarise a bench's own (non-peer) rows.

    WARPDEFORM_ASSETS=../shared/assets python bench/against_base.py [--base issue8-start] [--current REV] [--rounds 3]
        [--benches deform,bake] [--deform-args "--sizes 100000 --repeats 5"]
        [--bake-args "--repeats 3 --dense-points 50000"] [--json] [--keep]

``--current REV`` installs REV the same way and runs its scripts (default: this checkout's scripts and
the working tree as installed in this environment). The scripts run from a temporary folder with ``PYTHONSAFEPATH=1``; ``WARPDEFORM_ASSETS`` (default
``../shared/assets`` beside the checkout) is passed to both as an absolute path. Exit status 0, or 2
when a bench run fails (its stderr tail is printed).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shlex
import shutil
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from base_revision import (
    DEFAULT_BASE,
    BaseRevision,
    default_assets_folder,
    open_side,
    run_retrying,
    scratch_dir,
)

BENCHES = ("deform", "bake")
LINE = re.compile(r"^(\S+\.ms)\s+([-+0-9.eE]+|nan|inf)\b")
PEER = re.compile(r"(^|\.)usd")
"""Metric names of the USD peers (``usd_lbs_parallel``, ``usdskel_bake``, ...): the same code on both sides."""


def parse(stdout: str) -> dict[str, float]:
    metrics = {}
    for line in stdout.splitlines():
        match = LINE.match(line.strip())
        if match:
            metrics[match.group(1)] = float(match.group(2))
    return metrics


def run_bench(script: str, extra: list[str], env: dict, cwd: str, side: str, label: str, log,
              import_retries: int) -> tuple[dict[str, float], str]:
    result, seconds, _ = run_retrying([sys.executable, script, *extra], env=env, cwd=cwd,
                                      import_retries=import_retries if side == "current" else 0,
                                      log=log, label=f"{label} ({side})")
    if result.returncode:
        tail = "\n".join(result.stderr.strip().splitlines()[-8:])
        raise RuntimeError(f"{label} ({side}) exited {result.returncode}:\n{tail}")
    machine = next((line for line in result.stdout.splitlines() if line.startswith("# machine")), "")
    log(f"#   {label} {side}: {seconds:.0f} s")
    return parse(result.stdout), machine


def summarise(name: str, rounds: list[dict[str, dict[str, float]]]) -> list[dict]:
    """Rows: metric, base and current medians over rounds, ratio of medians, per-round ratio range."""
    common = [k for k in rounds[0]["base"] if all(k in r["base"] and k in r["current"] for r in rounds)]
    rows = []
    for metric in common:
        base = [r["base"][metric] for r in rounds]
        current = [r["current"][metric] for r in rounds]
        pairs = [c / b for b, c in zip(base, current, strict=True) if b > 0]
        b, c = statistics.median(base), statistics.median(current)
        rows.append({"bench": name, "metric": metric, "peer": bool(PEER.search(metric)), "base_ms": b,
                     "current_ms": c, "ratio": c / b if b > 0 else math.nan,
                     "ratio_min": min(pairs, default=math.nan), "ratio_max": max(pairs, default=math.nan)})
    only = sorted({k for r in rounds for side in ("base", "current") for k in r[side]} - set(common))
    if only:
        rows.append({"bench": name, "metric": None, "missing": only})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default=DEFAULT_BASE, help=f"revision to compare against (default {DEFAULT_BASE})")
    parser.add_argument("--current", default=None, metavar="REV",
                        help="install REV as the current side too (default: the working tree as installed here)")
    parser.add_argument("--benches", default=",".join(BENCHES), help="comma list of deform, bake (default both)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating base/current runs of each bench (default 3)")
    for name in BENCHES:
        parser.add_argument(f"--{name}-args", default="", metavar="ARGS",
                            help=f"arguments for both sides' bench_{name}.py, one shell-quoted string")
    parser.add_argument("--assets", default=default_assets_folder(),
                        help="WARPDEFORM_ASSETS for both sides (default $WARPDEFORM_ASSETS, else ../shared/assets)")
    parser.add_argument("--import-retries", type=int, default=2, metavar="N",
                        help="retry a current run that fails with an ImportError-like error N times, 30 s apart")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    parser.add_argument("--keep", action="store_true", help="keep the base worktree and install")
    args = parser.parse_args()
    benches = [b for b in args.benches.split(",") if b]
    if not benches or any(b not in BENCHES for b in benches) or args.rounds < 1:
        parser.error(f"--benches: choose from {', '.join(BENCHES)}; --rounds >= 1")
    log = (lambda message: print(message, file=sys.stderr, flush=True)) if args.json else \
        (lambda message: print(message, flush=True))
    extra_env = {"WARPDEFORM_ASSETS": args.assets} if os.path.isdir(args.assets) else {}
    if not extra_env:
        log(f"# {args.assets} is not a folder: the benches run without the shared assets")

    work = scratch_dir("warpdeform-against-")
    results: dict[str, list[dict]] = {b: [] for b in benches}
    machines = set()
    try:
        with contextlib.ExitStack() as stack:
            base = stack.enter_context(BaseRevision(args.base, keep=args.keep, log=log))
            current = stack.enter_context(open_side(args.current, keep=args.keep, log=log))
            log(f"# base: {base.description}; current: {current.description}")
            scripts = {}
            for name in benches:
                scripts[name] = {side: os.path.join(code.root, "bench", f"bench_{name}.py")
                                 for side, code in (("base", base), ("current", current))}
                for side, script in scripts[name].items():
                    if not os.path.isfile(script):
                        raise RuntimeError(f"{side} has no bench/bench_{name}.py")
            envs = {"base": base.env(extra_env), "current": current.env(extra_env)}
            retries = args.import_retries if args.current is None else 0
            for r in range(args.rounds):
                order = ("base", "current") if r % 2 == 0 else ("current", "base")
                log(f"# round {r + 1}/{args.rounds}: {' then '.join(order)}")
                for name in benches:
                    extra = shlex.split(getattr(args, f"{name}_args"))
                    measured = {}
                    for side in order:
                        measured[side], machine = run_bench(scripts[name][side], extra, envs[side], work, side,
                                                            f"bench_{name}", log, retries)
                        machines.add(machine)
                    results[name].append(measured)
    except RuntimeError as error:
        print(f"against_base.py: {error}", file=sys.stderr)
        return 2
    finally:
        shutil.rmtree(work, ignore_errors=True)

    rows = [row for name in benches for row in summarise(name, results[name])]
    geomeans = {}
    for name in benches:
        own = [row["ratio"] for row in rows if row["bench"] == name and row.get("metric") and not row["peer"]
               and row["ratio"] > 0 and math.isfinite(row["ratio"])]
        peers = [row["ratio"] for row in rows if row["bench"] == name and row.get("metric") and row["peer"]
                 and row["ratio"] > 0 and math.isfinite(row["ratio"])]
        geomeans[name] = {key: math.exp(statistics.fmean(math.log(v) for v in values)) if values else math.nan
                          for key, values in (("own", own), ("peer", peers))}
    if args.json:
        print(json.dumps({"base": base.description, "current": current.description,
                          "rounds": args.rounds, "machines": sorted(machines), "rows": rows, "geomean": geomeans,
                          "args": {b: getattr(args, f"{b}_args") for b in benches}},
                         indent=1, default=str))
        return 0
    for machine in sorted(machines):
        print(machine)
    print(f"# ratio = current / base of the median over {args.rounds} alternating rounds (< 1: current faster); "
          f"[per-round range]; base {base.description}, current {current.description}")
    width = max((len(row["metric"]) for row in rows if row.get("metric")), default=20)
    for row in rows:
        if not row.get("metric"):
            print(f"# {row['bench']}: metrics on one side only (not compared): {', '.join(row['missing'])}")
            continue
        print(f"{row['metric']:<{width}}  base {row['base_ms']:9.4g} ms  current {row['current_ms']:9.4g} ms  "
              f"ratio {row['ratio']:.3f} [{row['ratio_min']:.3f}-{row['ratio_max']:.3f}]"
              + ("  peer" if row["peer"] else ""))
    for name, g in geomeans.items():
        print(f"bench_{name}.geomean.ratio_current_over_base {g['own']:.3f}    # peer rows (noise floor): {g['peer']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
