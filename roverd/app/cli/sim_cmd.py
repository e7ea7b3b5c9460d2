"""`roverd sim`: the whole story on the simulated rover — teach, evolve, test, report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from roverd.app.cli.arguments import whole_number
from roverd.app.config import DEFAULT_CONFIG, PROFILE_NAMES, RoverConfig, load_config
from roverd.core.controller import Controller
from roverd.core.regions import RegionLayout
from roverd.errors import InputError


def _regions(value: str) -> str:
    try:
        return RegionLayout.parse(value).name
    except InputError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `sim`."""
    parser = sub.add_parser(
        "sim",
        help="teach, evolve and test on the simulated rover; writes a report",
        description=(
            "The daemon's own Runtime under a virtual clock, taught by a simulated person on a "
            "phone (reaction times, held presses, look-aways): Train Vision (30 road samples) and "
            "Training ([cases] per_command cases per command: 25, the thesis 15) on the training "
            "track, evolution from 10 cases per command on, timed by a cost model (the shipped "
            "Raspberry Pi 4 figures, or a rover's own with --cost-model), "
            "coaching passes, then the clockwise and counter-clockwise test laps (thesis 4.2.3). "
            "Progress on stderr, in the order of events; hot swaps summed up at most once a "
            "minute of simulated time, with the trend of the best fitness (lower is better)."
        ),
    )
    parser.add_argument(
        "--track", default="testing", help="test track: testing (built in) or a track JSON file"
    )
    parser.add_argument(
        "--regions",
        type=_regions,
        default=None,
        help="static32, fixedN or variableN (default: [evolution] regions)",
    )
    parser.add_argument(
        "--generations",
        type=whole_number(1, "generations"),
        default=None,
        help="generations to evolve (default: [evolution] generations)",
    )
    parser.add_argument(
        "--weights",
        choices=("evolve", "backprop"),
        default=None,
        help="how the net's weights are found (default: [evolution] weights)",
    )
    parser.add_argument(
        "--seed", type=whole_number(0, "seed"), default=1, help="training set seed (default 1)"
    )
    parser.add_argument(
        "--profile",
        choices=PROFILE_NAMES,
        default=None,
        help="learning profile for the keys the config file leaves out (default: the file's "
        "[learning] profile, else roverd)",
    )
    parser.add_argument(
        "--cost-model",
        default=None,
        metavar="FILE",
        help="what a generation costs on the rover to model: a cost_model.json `roverd bench` wrote "
        "(in the state directory); default: [sim] cost_model, else the shipped Raspberry Pi 4 figures",
    )
    parser.add_argument("--out", default="sim-report", help="report directory (default sim-report)")
    parser.add_argument("--config", default=str(DEFAULT_CONFIG), help="configuration file")
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object with the numbers on stdout"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.set_defaults(func=run)


def _load(path: str, profile: str | None) -> RoverConfig:
    chosen = None if Path(path) == DEFAULT_CONFIG else path
    return load_config(chosen, profile=profile, default_profile="roverd")  # type: ignore[arg-type]


def run(args: argparse.Namespace) -> int:
    """Run one training set and write its report."""
    from roverd.app.lab.report import write_report
    from roverd.app.lab.rig import load_track
    from roverd.app.lab.training_set import TrainingSetSpec, first_frame, run_training_set

    config = _load(args.config, args.profile)
    if args.cost_model is not None:  # this rover's figures, not a constant rate
        from roverd.app.learning.cost_model import cost_model_of

        cost_model_of(args.cost_model)  # a bad file fails before any driving
        config = config.model_copy(update={"sim": config.sim.model_copy(
            update={"cost_model": args.cost_model, "evolution_generations_per_s": 0.0})})
    evo = config.evolution
    spec = TrainingSetSpec(
        regions=args.regions or evo.regions,
        generations=args.generations or evo.generations,
        weights=args.weights or evo.weights,
        seed=args.seed,
        track=args.track,
    )
    track = load_track(spec.track)  # a bad track file fails before any driving

    def say(line: str) -> None:
        if not args.quiet:
            print(f"roverd sim: {line}", file=sys.stderr, flush=True)

    from roverd.workers import spawn_pool

    with spawn_pool() as pool:  # evolution runs in the daemon's worker pool; hot-swaps are said
        result = run_training_set(spec, config, executor=pool, progress=say)
    frame, _pose = first_frame(spec, config)
    controller = Controller.from_json(result.controller_json)
    report = write_report(result, args.out, track, frame, controller.region_values(frame).tolist())
    say(f"report written to {report}")
    if args.json:
        print(json.dumps(result.to_dict()))
    else:
        print(
            f"{result.corners_passed} of {result.corners_total} corners "
            f"({100 * result.success:.2f} %) with {result.regions}, {result.generations} "
            f"generations, seed {result.seed}, profile {result.profile}; coverage "
            f"{100 * result.coverage:.1f} %, best fitness {result.best_fitness:.4f}; teaching "
            f"{result.presses} presses in {result.teaching_minutes:.1f} simulated minutes; "
            f"evolution at {result.evolution_generations_per_s:.0f} generations a second on average "
            f"({result.cost_model or 'a constant rate'}); report: {report}"
        )
    return 0
