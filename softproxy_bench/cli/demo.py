"""``softproxy demo``: a shipped policy on its calibrated proxy and transferred to the FEM,
as a table and a Rerun recording of both."""

from __future__ import annotations

import argparse

from softproxy_bench.cli.common import positive_int


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``demo`` and its options."""
    demo = commands.add_parser(
        "demo",
        help="the main job: a shipped policy on its calibrated proxy, then transferred to "
        "the FEM; a table and a Rerun recording of both",
    )
    demo.add_argument("--robot", default="Trunk", help="Trunk (default) or Multigait")
    demo.add_argument(
        "--out", default="out/demo", help="folder of the recording ROBOT.rrd (default out/demo)"
    )
    demo.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        help="at most this many env steps per episode (default: the Trunk's full episode, "
        "20; the Multigait's gait cycle, 7 of its 12, to keep it near 3 min)",
    )
    demo.add_argument("--seed", type=int, default=10_000, help="reset seed (the goal)")
    demo.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Play the demo and print its table and recording."""
    from softproxy_bench.bench import demo

    result = demo.run_demo(args.robot, args.out, args.steps, args.seed)
    shortened = (
        "the full episode"
        if result.steps >= result.full_steps
        else f"of the full episode's {result.full_steps}: --steps {result.full_steps} plays it all"
    )
    print(
        f"\n{result.robot}: {result.agent}'s shipped policy, reset seed {args.seed}, at most "
        f"{result.steps} env steps ({shortened})\n"
    )
    print(demo.demo_table(result))
    fem = result.fem
    print(
        f"\ngap        |FEM − proxy| {result.gap:.1%} of the robot's length; tracking error "
        f"{fem['tracking_error'] * 1e3:.2f} mm (FEM's skeleton to the proxy's, mean over steps)"
    )
    if fem["diverged"]:
        print(f"diverged   {fem['diverged_reason']} (FEM)")
    print("wall times: the proxy's unrecorded, the FEM's with its QPs and its recording")
    print(f"recording  {result.recording} (proxy/ and fem/ side by side on one sim_time)")
    print(f"open it    rerun {result.recording}")
    return 0
