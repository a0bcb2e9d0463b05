"""Offline regression: replay a bag of the graph through the core and compare the commands.

``aerial-manip-evaluate BAG [--config FILE ...] [--namespace NS]`` reads a bag, feeds the
recorded inputs of each node through the core, deterministically (no executor, no wall clock:
the bag's own message stamps and receive times), and compares what the core computes with what
the node recorded. Each node is checked as a stage of its own, fed with the recorded inputs of
that node, so that a regression shows up in the stage that has it: ``mocap``
(:mod:`.stage_mocap`: the MOCAP filter), ``reference`` (:mod:`.stage_reference`: the NSB
generator) and ``uav`` (:mod:`.stage_uav`: the position loop, through the node's own tick
:func:`~aerial_manip_ros.core.loops.uav_tick`).

The bag is read into streams converted as the nodes convert them (:mod:`.streams`, shared with
the report); which recorded message a node had at a tick is inferred (:mod:`.inputs`); the
configurations come from the graph's parameter files (:mod:`.configs`); the tolerances and the
results are in :mod:`.results`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ..core.errors import ConfigError
from .bagio import BagError
from .configs import GraphConfigs, default_config_files, load_configs
from .results import (
    DEFAULT_MIN_COVERAGE,
    DEFAULT_TOLERANCES,
    ErrorStats,
    Evaluation,
    StageResult,
    Tolerance,
)
from .stage_mocap import mocap_stage
from .stage_reference import reference_stage
from .stage_uav import flight_setpoints, pair_estimates, uav_stage
from .streams import Stream, read_streams

__all__ = ["DEFAULT_MIN_COVERAGE", "DEFAULT_TOLERANCES", "STAGES", "ErrorStats", "Evaluation",
           "GraphConfigs", "StageResult", "Stream", "Tolerance", "default_config_files",
           "evaluate", "flight_setpoints", "load_configs", "main", "mocap_stage",
           "pair_estimates", "read_streams", "reference_stage", "uav_stage"]

STAGES = ("mocap", "reference", "uav")

_STAGE_TOPICS = {
    "mocap": (("mocap/pose", "odom"), ()),
    "reference": (("odom", "joint_states", "reference/uav", "reference/arm"),
                  ("reference/ee_desired", "mission/start", "reference/ee")),
    "uav": (("odom", "reference/uav", "setpoint/attitude", "setpoint/thrust", "mission/start"),
            ("estimates",)),
}


def evaluate(bag: str | Path, config_files: Sequence[str | Path] | None = None,
             namespace: str = "", stages: Sequence[str] = STAGES,
             resync: bool = True,
             progress: bool | None = False) -> Evaluation:
    """Replay ``bag`` through the core, stage by stage (see the module docstring).

    ``config_files``: the graph's ROS parameter files (default: the package's twin.yaml);
    ``namespace``: the graph's namespace in the bag's topic names. Raises BagError (a missing
    bag or topic, a truncated file) and ConfigError (an invalid parameter file).
    """
    unknown = [st for st in stages if st not in STAGES]
    if unknown:
        raise ValueError(f"unknown stages {unknown}; expected some of {list(STAGES)}")
    cfgs = load_configs(config_files, namespace)
    required = sorted({t for st in stages for t in _STAGE_TOPICS[st][0]})
    optional = sorted({t for st in stages for t in _STAGE_TOPICS[st][1]} - set(required))
    streams = read_streams(bag, namespace, required + optional, required, cfgs.joint_names,
                           progress, "evaluating: reading bag")
    start = streams.get("mission/start")
    if start is not None and len(start):
        t0_ns, start_s = start.stamp_ns[0], start.values[0]
    else:
        firsts = [st.recv_ns[0] for st in streams.values() if len(st)]
        t0_ns, start_s = (min(firsts) if firsts else 0), None
    results: dict[str, StageResult] = {}
    for st in stages:
        if st == "mocap":
            results[st] = mocap_stage(cfgs.mocap, streams["mocap/pose"], streams["odom"], t0_ns)
        elif st == "reference":
            results[st] = reference_stage(cfgs, streams, t0_ns)
        else:
            results[st] = uav_stage(cfgs, streams, t0_ns, resync)
        invalid = {t: streams[t].invalid for t in _STAGE_TOPICS[st][0] if streams[t].invalid}
        if invalid:
            results[st].notes.append("messages the node ignores (not finite, joints "
                                     f"missing): {invalid}")
    return Evaluation(str(bag), namespace, tuple(str(f) for f in cfgs.files), t0_ns, start_s,
                      results)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aerial-manip-evaluate",
        description="Replay a bag of the graph through the core (MOCAP filter, NSB generator, "
                    "UAV position loop) and compare with the recorded odometry, references "
                    "and setpoints. Exit status 1 when outside the tolerances.")
    parser.add_argument("bag", help="rosbag2 directory")
    parser.add_argument("--config", action="append", default=[], metavar="FILE",
                        help="ROS parameter file of the graph (repeatable, later ones "
                             "override; default: twin.yaml)")
    parser.add_argument("--namespace", default="", help="namespace of the graph in the bag")
    parser.add_argument("--stages", default=",".join(STAGES),
                        help=f"comma-separated stages (default: {','.join(STAGES)})")
    parser.add_argument("--free-run", action="store_true",
                        help="do not resynchronize m̂, F̂_q to the recorded estimates")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    stages = [st.strip() for st in args.stages.split(",") if st.strip()]
    try:
        evaluation = evaluate(args.bag, args.config or None, args.namespace, stages,
                              not args.free_run, progress=None)
    except BagError as err:
        print(f"aerial-manip-evaluate: {err}", file=sys.stderr)
        return 1
    except ConfigError as err:
        print(f"aerial-manip-evaluate: invalid configuration: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"aerial-manip-evaluate: {err}", file=sys.stderr)
        return 2
    print(evaluation.table())
    if args.json:
        Path(args.json).write_text(json.dumps(evaluation.to_dict(), indent=2) + "\n")
    return 1 if evaluation.within() else 0


if __name__ == "__main__":
    raise SystemExit(main())
