"""Pose solve (SKETCH.md 4.3, 9.1): a 5-joint chain posed from a baseline and an offset stroke, on the CPU.

Rig: a 5-joint chain along +x (1-unit bones), a perspective camera 9 units away (1280x720, vertical fov
0.8 rad), a target pose turning every bone in the image plane (15, -20, 25, -10 degrees); strokes drawn
along the projected rest and target bones (12 samples per bone), dense 256-sample polylines already
made (what an :class:`~warpdeform.sketch.strokes.Operation` hands the solver). No mesh: the solve only.

Timed (median [min-max] of ``--repeats`` rounds, each round running every case ``--calls`` times in
turn, so a neighbour's load falls on all of them alike), two figures per case: ``call`` is the whole
``solve_chain_pose`` call (correspondence, solve and the result's SKETCH.md 9.1 metrics, of which the
curve metric's 200-sample closest points cost ~1.3 ms), ``solve`` the correspondence and the solve
alone (the result's own ``runtime_ms``; the figure the 5 ms target is about):

- ``greedy``: the fast default, ``view_plane`` rotation about the forward axis, greedy passes only (the
  issue's target: <= 5 ms);
- ``greedy_view_ray``: the same about SKETCH.md 4.3.1's view ray;
- ``sphere``: the foreshortening solve;
- ``greedy_stretch``: greedy with stretch on, a 1.25x longer stroke;
- peer ``lm``: greedy then the global ``scipy.optimize.least_squares`` refinement (SKETCH.md's default
  ``solver="lm"``; SciPy imported before timing);
- peer ``lm_from_input``: the plain least-squares solve started from the input pose instead of the
  greedy solution.

Prints ``name.metric value`` lines, the joint error of each case against the target, and ratios (> 1:
slower than ``greedy``).

    python bench/bench_pose.py [--repeats 9] [--calls 20] [--joints 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import machine

from warpdeform.sketch.camera import SketchCamera
from warpdeform.sketch.pose import (
    JointPose,
    PoseOptions,
    StretchOptions,
    _ChainState,
    _Projector,
    chain_world,
    dense_strokes,
    joint_targets,
    refine_least_squares,
    solve_chain_pose,
)


def drawn(pixels: np.ndarray, per_bone: int = 12) -> np.ndarray:
    parts = [np.linspace(pixels[i], pixels[i + 1], per_bone, endpoint=False) for i in range(len(pixels) - 1)]
    return np.concatenate([*parts, pixels[-1:]])


def setup(joints: int):
    parents = np.arange(-1, joints - 1)
    translations = np.zeros((joints, 3))
    translations[1:, 0] = 1.0
    pose = JointPose(np.tile([0.0, 0.0, 0.0, 1.0], (joints, 1)), translations, np.ones((joints, 3)))
    camera = SketchCamera.look_at([(joints - 1) / 2.0, 0.0, 9.0], [(joints - 1) / 2.0, 0.0, 0.0], size=(1280, 720),
                                  fov=0.8)
    target = pose.copy()
    angles = np.resize([15.0, -20.0, 25.0, -10.0], joints - 1)
    for j, degrees in enumerate(angles):
        half = np.deg2rad(degrees) / 2.0
        target.rotations[j] = [0.0, 0.0, -np.sin(half), np.cos(half)]
    chain = np.arange(joints)
    rest_px, _ = camera.project(chain_world(pose, chain, np.eye(3), np.zeros(3))[0])
    target_px, _ = camera.project(chain_world(target, chain, np.eye(3), np.zeros(3))[0])
    return parents, pose, camera, chain, rest_px, target_px


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--joints", type=int, default=5)
    args = parser.parse_args()
    import scipy.optimize  # noqa: F401  (imported before timing: the lm cases then time the solve only)

    parents, pose, camera, chain, rest_px, target_px = setup(args.joints)
    baseline, offset, sigma = dense_strokes(drawn(rest_px), drawn(target_px))
    longer = target_px[0] + 1.25 * (target_px - target_px[0])
    _, offset_longer, _ = dense_strokes(drawn(rest_px), drawn(longer))

    def solve(options, strokes=offset):
        return solve_chain_pose(camera, parents, pose, chain, baseline, strokes, sigma, options=options)

    def lm_from_input():
        # The plain least-squares solve: angles (and nothing else) from zero, no greedy start, no metrics.
        started = time.perf_counter()
        options = PoseOptions()
        projector = _Projector(camera, options.axis)
        joints0_px, _ = projector.project(chain_world(pose, chain, np.eye(3), np.zeros(3))[0])
        targets, _ = joint_targets(baseline, offset, sigma, joints0_px)
        targets[0] = joints0_px[0]
        state, *_ = refine_least_squares(lambda: _ChainState(pose, parents, chain, np.eye(4)), projector, targets,
                                         np.zeros(len(chain) - 1), None, options)
        state.solve_ms = (time.perf_counter() - started) * 1e3
        return state

    def solve_ms(result) -> float:
        if hasattr(result, "solve_ms"):
            return result.solve_ms
        runtime = result.metrics["runtime_ms"]
        return runtime["correspondence"] + runtime["solve"]

    cases = {
        "greedy": lambda: solve(PoseOptions(solver="greedy")),
        "greedy_view_ray": lambda: solve(PoseOptions(solver="greedy", axis="view_ray")),
        "sphere": lambda: solve(PoseOptions(solver="greedy", depth="sphere")),
        "greedy_stretch": lambda: solve(PoseOptions(solver="greedy", correspondence="absolute",
                                                    stretch=StretchOptions(enabled=True)), offset_longer),
        "lm": lambda: solve(PoseOptions(solver="lm")),
        "lm_from_input": lm_from_input,
    }
    errors = {}
    for name, case in cases.items():
        result = case()  # warm-up, and the accuracy of each case
        if name == "lm_from_input":
            errors[name] = float(np.linalg.norm(_Projector(camera).project(result.world()[0])[0] - target_px, axis=1).max())
        else:
            goal = longer if name == "greedy_stretch" else target_px
            errors[name] = float(np.linalg.norm(result.joints_px - goal, axis=1).max())
    times = {name: [] for name in cases}
    solves = {name: [] for name in cases}
    for _ in range(args.repeats):
        for name, case in cases.items():
            inner = []
            started = time.perf_counter()
            for _ in range(args.calls):
                inner.append(solve_ms(case()))
            times[name].append((time.perf_counter() - started) / args.calls)
            solves[name].append(float(np.median(inner)))
    print(f"# {machine()}")
    print(f"# {args.joints}-joint chain, 256-sample strokes, median [min-max] of {args.repeats} rounds x {args.calls} calls")
    for name in cases:
        values, inner = np.array(times[name]) * 1e3, np.array(solves[name])
        print(f"{name}.call_ms {np.median(values):.3f} [{values.min():.3f}-{values.max():.3f}]  "
              f"solve_ms {np.median(inner):.3f} [{inner.min():.3f}-{inner.max():.3f}]  joint_err_px {errors[name]:.3g}")
    base, base_solve = np.median(times["greedy"]), np.median(solves["greedy"])
    for name in cases:
        if name != "greedy":
            print(f"ratio.{name}/greedy call {np.median(times[name]) / base:.2f} solve "
                  f"{np.median(solves[name]) / base_solve:.2f}")
    iterations = {name: cases[name]().metrics["iterations"] for name in ("greedy", "lm")}
    print(f"# iterations: {iterations}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
