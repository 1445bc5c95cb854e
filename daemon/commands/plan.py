"""`atlascar2 plan SCENE.json`: plan one cycle on a scene file and print the whole result as one JSON object."""

from __future__ import annotations

import argparse
import json
import sys

from daemon.core.limits import number_arg


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plan", help="plan one cycle on a scene file and print the result as JSON",
        description="Run the arc planner once on SCENE (obstacle points in the vehicle frame, speed, attractor, "
                    "lane lines: docs/scene-format.md) and print every hypothesis with its score terms, the "
                    "chosen one and the advice as one JSON object (docs/planner.md). Exit 0 when planned (also "
                    "when no path is free: see 'reason'), 2 on a bad scene or configuration.")
    parser.add_argument("scene", help="scene file (JSON), e.g. docs/examples/wall_ahead.json")
    parser.add_argument("--mode", choices=["swept", "thesis"], default=None,
                        help="collision mode (default: the configuration's planner.collision_mode, 'swept')")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="configuration file for vehicle and planner settings (default: built-in defaults)")
    parser.add_argument("--indent", type=number_arg(0, 16, integer=True), default=None, metavar="N",
                        help="pretty-print with N spaces (default: one line)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from daemon.commands.common import load_config_or_report
    from daemon.core.errors import Atlascar2Error

    config = load_config_or_report(args.config, "atlascar2 plan")
    if config is None:
        return 2
    from daemon.core import jit

    if config.planner.jit_cache_dir is not None:
        jit.configure_cache_dir(config.planner.jit_cache_dir)
    from planner.arc_planner import ArcPlanner
    from planner.scene import load_scene

    try:
        scene = load_scene(args.scene)
        planner = ArcPlanner(config.planner, config.vehicle, mode=args.mode)
        result = planner.plan(scene.obstacles, scene.speed_mps, attractor=scene.attractor, route=scene.route,
                              lane_lines=scene.lane_lines)
    except Atlascar2Error as exc:
        print(f"atlascar2 plan: {exc}", file=sys.stderr)
        return 2
    output = result.to_dict()
    output["scene"] = str(args.scene)
    sys.stdout.write(json.dumps(output, indent=args.indent, allow_nan=False) + "\n")
    return 0
