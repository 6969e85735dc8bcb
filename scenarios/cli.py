"""The ``pour`` command line: run, validate, list, bench.

Errors in what the user gave (a scenario file, a flag) print one line and
exit 2; a run that fails writes nothing into the output folder (files are
written to a temporary folder first and moved in when complete).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import zipfile
from pathlib import Path

from scenarios.schema import SCHEMA, ScenarioError, default_scenario_path, load, shipped_scenarios

EXIT_USAGE = 2
EXIT_FAILED = 1
MAX_FALLBACK_SHARE = 0.01     # a run with more fallback ticks than this exits non-zero


def _fail(msg: str, code: int = EXIT_USAGE) -> int:
    print(f"pour: error: {msg}", file=sys.stderr)
    return code


def cmd_run(args: argparse.Namespace) -> int:
    from scenarios.outputs import write_run
    from scenarios.robot_io import Recording
    from scenarios.runner import run_episode
    from scenarios.summary import summarise, version

    path = Path(args.file) if args.file else default_scenario_path()
    scenario = load(path)
    if args.policy:
        scenario = scenario.replace("robot", policy=args.policy)
    if args.realtime:
        scenario = scenario.replace("robot", planner="async")
    elif scenario["robot"]["planner"] == "async":
        print(f"pour: warning: {path}: [robot] planner = \"async\" without --realtime: plans arrive when the planner "
              f"process answers, so the run depends on this machine's load (pour run --realtime paces it)",
              file=sys.stderr)
    for w in scenario.warnings:
        print(f"pour: warning: {w}", file=sys.stderr)
    out = Path(args.out) if args.out else Path("out") / scenario.name
    recording = Recording(version=version()) if scenario["record"]["sensors"] or args.sensors else None
    result = _run_with_progress(scenario, functools.partial(run_episode, recording=recording, realtime=args.realtime),
                                quiet=args.quiet)
    summary = summarise(result)
    written = write_run(result, summary, out, trace=scenario["record"]["trace"] and not args.no_trace,
                        plots=scenario["record"]["plots"] and not args.no_plots, recording=recording)
    if not args.quiet:
        _print_summary(summary, out, written)
    if summary["fallback_share"] > MAX_FALLBACK_SHARE:
        return _fail(f"{path}: {100 * summary['fallback_share']:.1f} % of ticks fell back to a safe action (more "
                     f"than {100 * MAX_FALLBACK_SHARE:g} %): the run's results are not the controller's; see "
                     f"{out / 'summary.json'} solver", EXIT_FAILED)
    return 0


def _run_with_progress(scenario, run_episode, quiet: bool):
    if quiet or not sys.stderr.isatty():
        return run_episode(scenario)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
                  TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task(scenario.name, total=1.0, sim="")

        def progress(done: float, total: float) -> None:
            bar.update(task, completed=done / total, sim=f"{done:5.1f}/{total:.0f} s sim")

        return run_episode(scenario, progress=progress)


def _print_summary(s: dict, out: Path, written: list[str]) -> None:
    conv = "never" if s["convergence_s"] is None else f"{s['convergence_s']:.1f} s"
    print(f"{s['name']} [{s['policy']}, person {s['person_model']}]: poured {s['poured_g']:.1f} g of "
          f"{s['target_g']:.1f} g (error {100 * s['rel_error']:.2f} %), spill {s['spill_g']:.1f} g")
    print(f"  interaction {s['interaction_s']:.2f} s, human work {s['human_work_j']:.2f} J, belief converged "
          f"{conv}, task {s['task_s']:.1f} s")
    sol = s["solver"]
    mpc = "" if sol["mpc_median_ms"] is None else f", MPC {sol['mpc_median_ms']:.2f}/{sol['mpc_p99_ms']:.2f} ms"
    print(f"  QP {sol['qp_median_us']:.0f}/{sol['qp_p99_us']:.0f} us (median/p99){mpc}, fallbacks "
          f"{sol['fallbacks']}, realtime x{s['realtime_factor']:.2f}")
    for row in s["pours"][1:] if len(s["pours"]) > 1 else []:
        print(f"  pour {row['pour']}: {row['poured_g']:.1f}/{row['target_g']:.1f} g, interaction "
              f"{row['interaction_s']:.2f} s")
    print(f"  wrote {', '.join(written)} to {out}")


def cmd_validate(args: argparse.Namespace) -> int:
    """Check every file; one line per file (ok, warning or the error), exit 2 if any is invalid."""
    bad = 0
    for f in args.files:
        try:
            s = load(f)
        except ScenarioError as exc:
            print(f"pour: error: {exc}", file=sys.stderr)
            bad += 1
            continue
        print(f"{f}: ok ({s.name})")
        for w in s.warnings:
            print(f"pour: warning: {w}", file=sys.stderr)
    return EXIT_USAGE if bad else 0


def cmd_list(args: argparse.Namespace) -> int:
    for p in shipped_scenarios():
        s = load(p)
        print(f"{p.name:28s} {s.name:24s} {s[''].get('description', '')}")
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    for section, keys in SCHEMA.items():
        print(f"[{section}]" if section else "(top level)")
        for k, spec in keys.items():
            rng = f" in [{spec.lo:g}, {spec.hi:g}]" if spec.lo is not None else ""
            ch = f" one of {', '.join(spec.choices)}" if spec.choices else ""
            print(f"  {k:22s} default {spec.default!r}{rng}{ch}  {spec.doc}")
    return 0


def cmd_flowplot(args: argparse.Namespace) -> int:
    from scenarios.plots import plot_flow_curves

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_flow_curves(out)
    print(f"wrote {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from scenarios import bench

    rows = bench.run(args.which, steps=args.steps)
    bench.print_table(rows)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": rows, "machine": bench.machine()}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from scenarios import bench

    def rows(path: str) -> list[dict]:
        try:
            return json.loads(Path(path).read_text())["rows"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ScenarioError(f"{path}: not a 'pour bench --json' file ({type(exc).__name__})") from None

    result = bench.compare(rows(args.old), rows(args.new), args.threshold)
    bench.print_compare(result)
    return 1 if any(r["regressed"] for r in result) else 0


def cmd_study(args: argparse.Namespace) -> int:
    from scenarios.study_report import write_report
    from scenarios.study_run import parse_people, run_study
    from scenarios.study_spec import load as load_study

    if args.workers is not None and args.workers < 1:
        raise ScenarioError(f"--workers: must be >= 1, got {args.workers}")
    if args.limit is not None and args.limit < 0:
        raise ScenarioError(f"--limit: must be >= 0, got {args.limit}")
    people = parse_people(args.people)
    spec = load_study(args.file)
    if people is not None and people[0] >= spec.people:
        raise ScenarioError(f"--people: {args.people} starts past the study's {spec.people} people (0-{spec.people - 1})")
    out = Path(args.out)
    show = not args.quiet and sys.stderr.isatty()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(), TextColumn("ETA"),
                  TimeRemainingColumn(), disable=not show, transient=True) as bar:
        task = bar.add_task(spec.name, total=None, failed=0)

        def progress(done: int, total: int, failed: int) -> None:
            bar.update(task, completed=done, total=total, failed=failed)

        res = run_study(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        limit=args.limit, outputs=args.outputs, people=people, on_progress=progress,
                        warn=lambda w: print(f"pour: warning: {w}", file=sys.stderr))
    report, _ = write_report(out)
    left = res.total - res.skipped - res.ran
    print(f"{spec.name}: {res.ran} runs in {res.wall_s:.0f} s ({res.failed} failed, {res.skipped} already in the "
          f"ledger, {left} left{', pool restarted ' + str(res.restarts) + 'x' if res.restarts else ''}); "
          f"report {report}")
    for line in res.errors[:10]:
        print(f"  failed: {line}")
    return 0


def cmd_study_report(args: argparse.Namespace) -> int:
    from scenarios.study_report import write_report

    path, _ = write_report(Path(args.dir))
    print(f"wrote {path}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from scenarios.viewer import NoDisplayError, require_display

    path = Path(args.file) if args.file else default_scenario_path()
    scenario = load(path)
    if args.target is not None:
        scenario = scenario.replace("person", target_g=args.target)
    if args.policy:
        scenario = scenario.replace("robot", policy=args.policy)
    try:
        require_display()
    except NoDisplayError as e:
        return _fail(str(e))
    from scenarios.viewer import passive_viewer

    return _view(scenario, args, passive_viewer)


def _view(scenario, args: argparse.Namespace, display_factory) -> int:
    """The live run behind ``pour view`` (the display is a parameter: tests pass a stand-in)."""
    from scenarios.outputs import write_run
    from scenarios.summary import summarise
    from scenarios.viewer import LiveSession, hidden_target_line, run_live

    out = Path(args.out) if args.out else Path("out") / f"{scenario.name}-view"
    session = LiveSession(display_factory, person_mode=args.person, realtime=not args.fast)
    try:
        result = run_live(scenario, session)
    except Exception as e:            # a window that will not open: one line
        return _fail(f"the viewer failed: {type(e).__name__}: {e}".splitlines()[0], EXIT_FAILED)
    summary = summarise(result)
    written = write_run(result, summary, out, trace=scenario["record"]["trace"], plots=scenario["record"]["plots"])
    if not args.quiet:
        print(hidden_target_line(result))
        _print_summary(summary, out, written)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Feed a run's recorded sensor stream through a freshly built robot stack; exit 1 unless every
    command it sends equals the recorded one bit for bit."""
    from scenarios.robot_io import Recording, replay
    from scenarios.runner import build
    from scenarios.summary import version

    run_dir = Path(args.run_dir)
    for name in ("scenario.toml", "sensors.npz"):
        if not (run_dir / name).is_file():
            hint = " (run it with `pour run --sensors` or [record] sensors = true)" if name == "sensors.npz" else ""
            return _fail(f"{run_dir / name}: not found{hint}")
    scenario = load(run_dir / "scenario.toml")
    if scenario["robot"]["planner"] == "async":
        return _fail(f"{run_dir / 'scenario.toml'}: [robot] planner: \"async\" (a --realtime run): its plans arrived "
                     f"when the planner process answered, which no replay reproduces; record a lockstep run")
    try:
        recording = Recording.load(run_dir / "sensors.npz")
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
        return _fail(f"{run_dir / 'sensors.npz'}: not a whole sensor recording ({e})")
    if recording.version and recording.version != version():
        print(f"pour: warning: {run_dir / 'sensors.npz'} was recorded by phri-pour {recording.version}, replayed by "
              f"{version()}: a difference may be the code's, not nondeterminism", file=sys.stderr)
    _, robot, _ = build(scenario)
    try:
        io = replay(robot, recording)
    finally:
        robot.close()
    if io.mismatches:
        k = io.first_mismatch
        print(f"{run_dir}: {io.mismatches} of {recording.ticks} commands differ from the recorded ones, the first "
              f"at tick {k} (t = {recording.t[k]:.3f} s)", file=sys.stderr)
        return EXIT_FAILED
    if not args.quiet:
        print(f"{run_dir}: {recording.ticks} ticks replayed, every command identical to the recorded one bit for bit")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from scenarios.gl import choose_offscreen_backend

    try:
        choose_offscreen_backend()             # before mujoco is imported
    except RuntimeError as e:
        return _fail(str(e))
    from scenarios.render import RenderError, RenderOptions, parse_size, render_run
    from scenarios.video import VideoError

    run_dir = Path(args.run_dir)
    out = Path(args.out) if args.out is not None else run_dir / "run.gif"
    try:
        w, h = parse_size(args.size)
        opts = RenderOptions(fps=args.fps, width=w, height=h, camera=args.camera, start_s=args.start,
                             end_s=args.end, speed=args.speed)
        n = _render_with_progress(run_dir, out, opts, render_run, quiet=args.quiet)
    except (RenderError, VideoError) as e:
        return _fail(str(e))
    if not args.quiet:
        print(f"wrote {out} ({n} frames at {opts.fps:g} fps, {opts.width}x{opts.height})")
    return 0


def _render_with_progress(run_dir, out, opts, render_run, quiet: bool) -> int:
    if quiet or not sys.stderr.isatty():
        return render_run(run_dir, out, opts)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn(f"[bold]render {out.name}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  transient=True) as bar:
        task = bar.add_task("frames", total=None)
        return render_run(run_dir, out, opts, progress=lambda k, n: bar.update(task, completed=k, total=n))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pour", description="A simulated Panda that learns a pouring target from "
                                                         "a person's pushes.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run one scenario and write summary.json, trace.csv and plots")
    r.add_argument("file", nargs="?", help="scenario TOML (default: the shipped rice_150g.toml)")
    r.add_argument("--out", help="output folder (default: out/<scenario name>)")
    r.add_argument("--policy", choices=SCHEMA["robot"]["policy"].choices, help="override [robot] policy")
    r.add_argument("--no-trace", action="store_true", help="skip trace.csv")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--sensors", action="store_true", help="also write sensors.npz (the robot's sensor stream "
                                                           "and commands) for `pour replay`")
    r.add_argument("--realtime", action="store_true", help="pace the loop to the wall clock at 1 kHz with the "
                                                            "planner in its own process; deadline misses in "
                                                            "summary.json realtime")
    r.add_argument("--quiet", action="store_true", help="no progress bar, no summary print")
    r.set_defaults(fn=cmd_run)
    rp = sub.add_parser("replay", help="feed a run's recorded sensors (sensors.npz) through a fresh robot stack "
                                       "and check its commands are the recorded ones, bit for bit")
    rp.add_argument("run_dir", help="a `pour run --sensors` output folder")
    rp.add_argument("--quiet", action="store_true", help="print nothing when the replay matches")
    rp.set_defaults(fn=cmd_replay)
    st = sub.add_parser("study", help="run a population study (people x policies) into a resumable ledger")
    st.add_argument("file", help="study TOML (see studies/)")
    st.add_argument("--out", required=True, help="study folder: ledger.sqlite, report.md, plots")
    st.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    st.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT, or 'local' "
                                                      "for a LocalCluster (needs phri-pour[cluster])")
    st.add_argument("--resume", action="store_true", help="continue the study in --out, skipping recorded runs")
    st.add_argument("--limit", type=int, default=None, help="run at most N runs now (resume later)")
    st.add_argument("--people", default=None, metavar="LO-HI",
                    help="only people LO..HI of the population (inclusive; same run keys as the whole study)")
    st.add_argument("--outputs", action="store_true", help="also write each run's trace and plots under "
                                                           "DIR/runs/")
    st.add_argument("--quiet", action="store_true", help="no progress bar")
    st.set_defaults(fn=cmd_study)
    sr = sub.add_parser("study-report", help="(re)write DIR/report.md and its plots from a study's ledger")
    sr.add_argument("dir")
    sr.set_defaults(fn=cmd_study_report)
    vw = sub.add_parser("view", help="watch a run live in MuJoCo's viewer; drag the cup with the mouse to push "
                                     "(needs a display)")
    vw.add_argument("file", nargs="?", help="scenario TOML (default: the shipped rice_150g.toml)")
    vw.add_argument("--person", choices=("mouse", "sim", "both"), default="mouse",
                    help="who pushes: your mouse (default), the simulated person, or both")
    vw.add_argument("--target", type=float, default=None, help="the hidden target (g) for this session")
    vw.add_argument("--policy", choices=SCHEMA["robot"]["policy"].choices, help="override [robot] policy")
    vw.add_argument("--out", help="where the run is written when the window closes (default out/<name>-view)")
    vw.add_argument("--fast", action="store_true", help="do not pace to the wall clock")
    vw.add_argument("--quiet", action="store_true", help="no summary print")
    vw.set_defaults(fn=cmd_view)
    rn = sub.add_parser("render", help="a video (.gif, or .mp4 with phri-pour[video]) of a finished run, "
                                       "from its trace, offscreen")
    rn.add_argument("run_dir", help="a run folder written by pour run (scenario.toml, trace.csv)")
    rn.add_argument("--out", help="output .gif or .mp4 (default RUN_DIR/run.gif)")
    rn.add_argument("--fps", type=float, default=30.0, help="frames per second of video (default 30)")
    rn.add_argument("--size", default="640x480", help="WIDTHxHEIGHT, caption strip included (default 640x480)")
    rn.add_argument("--camera", default="overview", help="overview | side | front, or a camera in the model")
    rn.add_argument("--start", type=float, default=0.0, help="first second of the run to show")
    rn.add_argument("--end", type=float, default=None, help="last second of the run to show")
    rn.add_argument("--speed", type=float, default=1.0, help="playback speed (2: twice as fast)")
    rn.add_argument("--quiet", action="store_true", help="no progress bar")
    rn.set_defaults(fn=cmd_render)
    v = sub.add_parser("validate", help="check scenario files without running them")
    v.add_argument("files", nargs="+")
    v.set_defaults(fn=cmd_validate)
    sub.add_parser("list", help="list the shipped scenarios").set_defaults(fn=cmd_list)
    sub.add_parser("schema", help="print every scenario key with its default and range").set_defaults(fn=cmd_schema)
    f = sub.add_parser("flowplot", help="plot outflow vs tilt of every built-in material")
    f.add_argument("--out", default="out/flow_vs_tilt.png")
    f.set_defaults(fn=cmd_flowplot)
    b = sub.add_parser("bench", help="timing benchmarks (median/p95/p99)")
    b.add_argument("which", choices=("qp", "tick", "belief", "mpc", "granular", "study", "realtime", "all"))
    b.add_argument("--json", help="write {'rows': [...]} here")
    b.add_argument("--steps", type=int, default=None, help="samples per row (default per benchmark; realtime: runs)")
    b.set_defaults(fn=cmd_bench)
    c = sub.add_parser("compare", help="compare two 'pour bench --json' files (exit 1 if a median regressed)")
    c.add_argument("old")
    c.add_argument("new")
    c.add_argument("--threshold", type=float, default=0.10, help="allowed median slow-down (fraction)")
    c.set_defaults(fn=cmd_compare)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.fn(args)
    except ScenarioError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        return _fail("interrupted", EXIT_FAILED)
    except Exception as exc:  # a run-time failure: one line, non-zero, nothing half-written
        return _fail(f"{type(exc).__name__}: {exc}".splitlines()[0], EXIT_FAILED)


if __name__ == "__main__":
    sys.exit(main())
