"""Evaluate trained reaching policies, run them in the classic-MuJoCo pick and place and the
conveyor cell, and export them.

    python eval.py reach POLICY --episodes 50 --mode single --noise 0.01 --seed 0 --json
    python eval.py robustness POLICY                 # the paper's Table 3
    python eval.py experiments --suite compare --seeds 5 --out results/compare
    python eval.py pick-place POLICY --object mixed --episodes 50 --seed 0 --json [--video out.mp4] [--plots DIR]
    python eval.py belt POLICY --speeds 0.05 0.1 0.2 --episodes 50 --seed 0 --out DIR [--workers 2]
    python eval.py conveyor POLICY --belt-speed 0.1 --rate 4 --minutes 10 --seed 0 --json [--plots DIR] [--video FILE]
    python eval.py conveyor-sweep POLICY --rates 2 4 8 12 16 20 --minutes 10 --seed 0 --out DIR [--workers 2]
    python eval.py export POLICY --out policy.npz [--onnx policy.onnx]

POLICY is a run directory (its best policy) or an exported policy file (.npz); both are
checked in full before use. Pickles (.pkl, from older versions) are refused, never loaded.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

from mjx_grasp import phases


def _load(source: pathlib.Path):
    """The TrainConfig and the actors' parameters of a run directory or a policy file."""
    from mjx_grasp.export import actor_params
    from mjx_grasp.rundir import load_trained

    policy, cfg = load_trained(source)
    return cfg, actor_params(policy)


def _with_estimator(cfg, on: bool | None):
    """``cfg`` with the controller's estimator switched ``on`` or off (None: as trained)."""
    from mjx_grasp.config import EstimatorConfig

    if on is None:
        return cfg
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, estimator=EstimatorConfig(on, on)))


def reach(args: argparse.Namespace) -> dict:
    from mjx_grasp import reach as reach_lib
    from mjx_grasp.cli import check_sees_belt
    from mjx_grasp.evaluation import ReachEvaluator
    from mjx_grasp.reach import Spec

    cfg, actor = _load(args.policy)
    cfg = _with_estimator(cfg, args.estimator)
    if args.belt_speed > 0:
        check_sees_belt(args.policy, cfg, "--belt-speed")
    if args.belt_speed > 0 and not reach_lib.belt_moves(cfg.env):  # a stopped-belt config: let this one move
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, belt_speed=(0.0, args.belt_speed)))
    spec = Spec(action_noise=args.noise, target_noise=args.obs_noise, delay_prob=1.0 if args.delay else 0.0,
                belt_speed=args.belt_speed)
    evaluator = ReachEvaluator(cfg, args.episodes, args.seed, modes=(args.mode,), rule=args.rule)
    phases.mark("work")
    res = evaluator(actor, spec)[args.mode]
    if not args.json:
        steps = f"{res['mean_steps']:.1f}" if res["mean_steps"] is not None else "-"
        print(f"{args.mode}: success {res['success_rate']:.1%} (95% CI {res['ci95'][0]:.1%}-{res['ci95'][1]:.1%}), "
              f"mean steps {steps} over {args.episodes} episodes")
    return {"success_rate": res["success_rate"], "ci95": res["ci95"], "mean_steps": res["mean_steps"],
            "episodes": args.episodes, "mode": args.mode, "noise": args.noise, "obs_noise_m": args.obs_noise,
            "delay": args.delay, "rule": args.rule, "seed": args.seed, "belt_speed": args.belt_speed,
            "estimator": dataclasses.asdict(cfg.env.estimator)}


def robustness(args: argparse.Namespace) -> dict:
    from mjx_grasp.evaluation import robustness as table

    cfg, actor = _load(args.policy)
    cfg = _with_estimator(cfg, args.estimator)
    rules = ("hold", "count") if args.rule == "both" else (args.rule,)
    phases.mark("work")
    rows = table(cfg, actor, args.episodes, args.seed, tuple(args.noises), rules=rules, target_noise=args.obs_noise,
                 delay=args.delay, ceiling=not args.no_ceiling)
    if not args.json:
        extra = (f", camera noise {1000 * args.obs_noise:g} mm" if args.obs_noise else "") + (
            ", actions one step late" if args.delay else "") + (
            ", the controller's estimator on" if cfg.env.estimator.filter_camera else ", raw sensors")
        print(f"Table 3: success [95 % Wilson interval] and mean completion steps, {args.episodes} episodes per mode"
              f"{extra}; ceiling = the IK oracle under the same disturbances")
        cell = lambda e: f"{e['success_rate']:6.1%} [{e['ci95'][0]:5.1%}, {e['ci95'][1]:5.1%}] {_steps(e)}"
        print(f"{'rule':>5} | {'noise':>5} | {'':>7} | {'single-arm':>29} | {'dual-arm':>29} | paper (s / d)")
        for r in rows:
            paper = r["paper_success_pct"]
            ref = f"{paper['single']:.2f} / {paper['dual']:.2f}" if paper else "-"
            print(f"{r['rule']:>5} | {r['noise']:>5} | {'ours':>7} | {cell(r['single']):>29} | {cell(r['dual']):>29} | {ref}")
            if "ceiling" in r:
                c = r["ceiling"]
                print(f"{'':>5} | {'':>5} | {'ceiling':>7} | {cell(c['single']):>29} | {cell(c['dual']):>29} |")
    return {"episodes": args.episodes, "seed": args.seed, "estimator": dataclasses.asdict(cfg.env.estimator),
            "table": rows}


def _steps(e: dict) -> str:
    return f"{e['mean_steps']:5.1f}" if e["mean_steps"] is not None else "    -"


def experiments(args: argparse.Namespace) -> dict:
    from mjx_grasp.cli import check_output_file
    from mjx_grasp.experiments import run_suite
    from mjx_grasp.rundir import check_writable

    check_writable(args.out, "--out")
    check_output_file(args.out / "report.md", "the report")
    if args.runs is not None:
        check_writable(args.runs, "--runs")
    result = run_suite(args.suite, args.seeds, args.out, quick=args.quick, total_env_steps=args.total_env_steps,
                       progress=not args.no_progress, runs_dir=args.runs)
    if not args.no_progress:
        print((args.out / "report.md").read_text(), file=sys.stderr)
    return {"suite": args.suite, "out": str(args.out), "summary": result["summary"]}


def export(args: argparse.Namespace) -> dict:
    from mjx_grasp.cli import check_new_file
    from mjx_grasp.export import export_npz, export_onnx, onnx_checker
    from mjx_grasp.files import atomic_path
    from mjx_grasp.rundir import load_trained

    load_trained(args.policy)  # checked in full before anything is written
    phases.mark("work")
    check_new_file(args.out, "--out", args.overwrite)
    if args.onnx is not None:
        onnx_checker()  # the package is there
        check_new_file(args.onnx, "--onnx", args.overwrite)
    # all or nothing: both files are written under temporary names, then renamed together
    with atomic_path(args.out) as npz_tmp:
        export_npz(args.policy, npz_tmp)
        if args.onnx is not None:
            with atomic_path(args.onnx) as onnx_tmp:
                export_onnx(args.policy, onnx_tmp)
    return {"written": [str(args.out)] + ([str(args.onnx)] if args.onnx is not None else [])}


def pick_place(args: argparse.Namespace) -> dict:
    from mjx_grasp.cli import CliError, check_new_file, print_json
    from mjx_grasp.config import SequenceConfig, TrainConfig
    from mjx_grasp.evaluation import with_rule
    from mjx_grasp.media import MediaError, VideoRecorder, check_video_output
    from mjx_grasp.pick_place.suite import replay_suite
    from mjx_grasp.rundir import check_writable, load_trained

    if args.policy is None and args.reach != "ik":
        raise CliError(f"--reach {args.reach} needs a POLICY file or run directory (its step size and reach rules; "
                       "--reach ik, the scripted diagnostic, needs none)")
    policy, trained = load_trained(args.policy) if args.policy is not None else (None, None)
    # the policy's own reach rules (the defaults for the scripted diagnostic), with the overrides asked for
    env = with_rule(_with_estimator(trained or TrainConfig(), args.estimator), args.rule).env
    if args.plots is not None:
        check_writable(args.plots, "--plots")
    if args.video is not None:
        check_new_file(args.video, "--video", args.overwrite, suffix=".mp4")
        check_video_output(args.video_size[0], args.video_size[1])  # the renderer and the encoder work
    video = VideoRecorder(args.video, width=args.video_size[0], height=args.video_size[1]) if args.video else None

    def show(i: int, summary: dict) -> None:
        if args.json:
            print_json({"episode": i, **summary})
        else:
            print(f"episode {i:3d} {summary['kind']:<9} {summary['grasp']:<6} {summary['outcome']:<16} "
                  f"reach {summary['reach_steps']:3d} steps  {summary['detail']}", flush=True)

    phases.mark("work")
    result = replay_suite(policy, args.object, args.episodes, args.seed, args.noise, video=video,
                          plots_dir=args.plots, on_episode=show, progress=not args.json, reach=args.reach,
                          obs_noise=args.obs_noise, delay=args.delay, belt_speed=args.belt_speed,
                          env=env, seq=SequenceConfig(belt_reach=args.belt_reach))
    result.update(noise=args.noise, obs_noise_m=args.obs_noise, delay=args.delay, seed=args.seed,
                  belt_speed=args.belt_speed, belt_reach=args.belt_reach, estimator=dataclasses.asdict(env.estimator),
                  rule=env.reward.completion_rule)
    if video is not None:
        try:
            written = video.close()
        except MediaError as e:  # the results stand; the run still fails, since its video is missing
            print_json(result)
            raise CliError(str(e)) from None
        if written is not None and not args.json:
            print(f"video: {written}")
    if not args.json:
        print(f"success {result['success_rate']:.1%} (95% CI {result['ci95'][0]:.1%}-{result['ci95'][1]:.1%}) "
              f"over {result['episodes']} episodes; failures {result['failures']}")
    return result


def belt(args: argparse.Namespace) -> dict:
    from mjx_grasp.cli import CliError, check_sees_belt
    from mjx_grasp.pick_place.belt_sweep import SWEEP_FILES, belt_sweep, sweep_markdown, write_sweep
    from mjx_grasp.rundir import check_writable, load_trained

    _, trained = load_trained(args.policy)  # checked in full before any episode runs
    check_sees_belt(args.policy, trained, "a belt sweep")
    check_writable(args.out, "--out")
    taken = [name for name in SWEEP_FILES if (args.out / name).exists()]
    if taken and not args.overwrite:
        raise CliError(f"{args.out / taken[0]} exists; choose another --out or pass --overwrite")
    kinds = tuple(dict.fromkeys(args.objects))
    result = belt_sweep(args.policy, sorted(set(args.speeds)), args.episodes, args.seed, kinds, workers=args.workers,
                        progress=not args.json, belt_reach=args.belt_reach)
    written = write_sweep(result, args.out)
    if not args.json:
        print(sweep_markdown(result), end="")
    return {**result, "written": written}


def conveyor(args: argparse.Namespace) -> dict:
    from mjx_grasp.cell.report import CellVideo
    from mjx_grasp.cell.run import OutputError, run_conveyor
    from mjx_grasp.cli import CliError, check_new_file, check_sees_belt, print_json
    from mjx_grasp.config import CellConfig, SequenceConfig
    from mjx_grasp.media import MediaError, check_rendering, check_video_output
    from mjx_grasp.rundir import check_writable, load_trained

    policy, trained = load_trained(args.policy)  # checked in full before the run
    check_sees_belt(args.policy, trained, "the conveyor")
    check_rendering("the conveyor's camera")
    cfg = CellConfig(belt_speed=args.belt_speed, rate=args.rate, minutes=args.minutes,
                     mix=tuple(args.mix) if args.mix else CellConfig().mix, reach_hold_steps=args.reach_hold,
                     placement=args.placement)
    cfg.validate()
    plots = ("conveyor_timeline.png", "conveyor_throughput.png")
    if args.plots is not None:
        check_writable(args.plots, "--plots")
        taken = [n for n in plots if (args.plots / n).exists()]
        if taken and not args.overwrite:
            raise CliError(f"{args.plots / taken[0]} exists; choose another --plots or pass --overwrite")
    if args.video is not None:
        check_new_file(args.video, "--video", args.overwrite, suffix=".mp4")
        check_video_output(640, 480)  # the renderer and the encoder work here
    video = CellVideo(args.video) if args.video is not None else None

    def show(line: dict) -> None:
        if args.json:
            print_json(line)
        else:
            print(f"object {line['object']:3d} {line['kind']:<9} seen as {line['detected_class'] or '-':<6} "
                  f"arms {line['arms'] or '-'}  {line['outcome']:<7} {line['reason']}", flush=True)

    phases.mark("work")
    try:
        summary, written = run_conveyor(policy, cfg, args.seed, trained.env, SequenceConfig(belt_reach=args.belt_reach),
                                        noise=args.noise, reach=args.reach,
                                        plots_dir=args.plots, video=video, on_object=show,
                                        progress=not args.no_progress)
    except MediaError as e:
        raise CliError(str(e)) from None
    except OutputError as e:  # the results stand and are printed; the run still fails, its files are missing
        print_json(e.summary)
        raise CliError(str(e)) from None
    if not args.json:
        print(f"removed {summary['removed']} of {summary['objects']} ({summary['removal_rate']:.1%}); "
              f"{summary['picks_per_minute']} picks/min; {summary['arm_arm_contacts']} arm-arm contacts; "
              f"wall {summary['wall_s']} s ({summary['wall_s_per_simulated_minute']} s per simulated minute)")
        for path in written:
            print(f"wrote {path}")
    return {**summary, "written": written}


def conveyor_sweep(args: argparse.Namespace) -> dict:
    from mjx_grasp.cell.sweep import SWEEP_FILES, conveyor_sweep, sweep_markdown, write_sweep
    from mjx_grasp.cli import CliError, check_sees_belt
    from mjx_grasp.media import check_rendering
    from mjx_grasp.rundir import check_writable, load_trained

    _, trained = load_trained(args.policy)  # checked in full before any run
    check_sees_belt(args.policy, trained, "the conveyor")
    check_rendering("the conveyor's camera")
    check_writable(args.out, "--out")
    taken = [name for name in SWEEP_FILES if (args.out / name).exists()]
    if taken and not args.overwrite:
        raise CliError(f"{args.out / taken[0]} exists; choose another --out or pass --overwrite")
    result = conveyor_sweep(args.policy, args.rates, args.minutes, args.belt_speed, args.seed, args.workers,
                            progress=not args.json, belt_reach=args.belt_reach, placement=args.placement,
                            reach_hold=args.reach_hold)
    written = write_sweep(result, args.out)
    if not args.json:
        print(sweep_markdown(result), end="")
    return {**result, "written": written}


def parser() -> argparse.ArgumentParser:
    from mjx_grasp import cli
    from mjx_grasp.config import BELT_REACHES, COMPLETION_RULES, FOREIGN_KINDS, ROBUSTNESS_NOISES

    def belt_reach(sub: argparse.ArgumentParser) -> None:
        sub.add_argument("--belt-reach", choices=BELT_REACHES, default=BELT_REACHES[0],
                         help="how the reach meets an object on a moving belt: intercept (wait where it will be) "
                              "or track (chase it from the start); default intercept")

    def disturbances(sub: argparse.ArgumentParser, action: bool = True) -> None:
        if action:
            sub.add_argument("--noise", type=cli.noise, default=0.0, help="sigma of Gaussian noise on the actions")
        sub.add_argument("--obs-noise", type=cli.finite_float(0.0, 0.1, "--obs-noise"), default=0.0, metavar="M",
                         help="camera error: sigma (m) of Gaussian noise on each observed target")
        sub.add_argument("--delay", action="store_true", help="execute every action one step late")
        sub.add_argument("--estimator", action=argparse.BooleanOptionalAction, default=None,
                         help="the controller's camera filter and latency predictor (default: as the policy was trained)")
    from mjx_grasp.modes import MODE_LABELS, Mode

    p = argparse.ArgumentParser(description=__doc__, epilog=cli.COMPILE_CACHE_HELP,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    policy_help = "a run directory or an exported policy file (.npz)"
    r = sub.add_parser("reach", help="success rate and completion steps of the reaching policy")
    r.add_argument("policy", type=cli.file_path, help=policy_help)
    r.add_argument("--episodes", type=cli.episodes, default=50)
    r.add_argument("--mode", choices=MODE_LABELS, default=Mode.SINGLE.label)
    r.add_argument("--seed", type=cli.seed, default=0)
    r.add_argument("--rule", choices=COMPLETION_RULES, default=None,
                   help="completion rule: hold (50 steps in a row) or count (50 in the episode); default: the policy's")
    disturbances(r)
    r.add_argument("--belt-speed", type=cli.belt_speed, default=0.0,
                   help="m/s: the belt carries the targets at this speed (a conveyor-preset policy)")
    r.add_argument("--json", action="store_true", help="print only the JSON line")
    rp = sub.add_parser("pick-place", aliases=["replay"],
                        help="pick and place in classic MuJoCo: policy reach, scripted grasp sequence")
    rp.add_argument("policy", type=cli.file_path, nargs="?", help=policy_help)
    rp.add_argument("--reach", choices=["policy", "oracle", "ik"], default="policy",
                    help="oracle: the ceiling's controller (the IK solution of the true points, every step, under "
                         "the same noise) at the policy's step size; ik: a scripted diagnostic move, without noise")
    rp.add_argument("--object", choices=[*FOREIGN_KINDS, "mixed"], default="mixed")
    rp.add_argument("--episodes", type=cli.bounded_int(1, 100_000, "the episode count"), default=50)
    rp.add_argument("--seed", type=cli.seed, default=0)
    rp.add_argument("--noise", type=cli.noise, default=0.0, help="sigma of Gaussian noise on the policy's actions")
    rp.add_argument("--rule", choices=COMPLETION_RULES, default=None,
                    help="the reach's completion rule (default: the policy's, normally hold)")
    disturbances(rp, action=False)
    rp.add_argument("--belt-speed", type=cli.belt_speed, default=0.0,
                    help="m/s: the belt runs and carries the object and the coal (a conveyor-preset policy sees it)")
    belt_reach(rp)
    rp.add_argument("--json", action="store_true", help="one JSON line per episode, then the summary")
    rp.add_argument("--video", type=cli.file_path, default=None, help="MP4 of the first episode (needs EGL or OSMesa)")
    rp.add_argument("--video-size", type=cli.bounded_int(16, 4096, "a video side"), nargs=2, default=(640, 480),
                    metavar=("W", "H"))
    rp.add_argument("--plots", type=cli.folder, default=None, help="joint-angle and TCP-path PNGs per object kind")
    rp.add_argument("--overwrite", action="store_true", help="replace a video already there")
    bs = sub.add_parser("belt", help="pick-and-place success and cycle time per object kind against belt speed")
    bs.add_argument("policy", type=cli.file_path, help=policy_help + " of the conveyor preset")
    bs.add_argument("--speeds", type=cli.belt_speed, nargs="+", default=[0.05, 0.1, 0.2], metavar="V")
    bs.add_argument("--objects", choices=FOREIGN_KINDS, nargs="+", default=list(FOREIGN_KINDS), metavar="KIND",
                    help=f"object kinds, from {', '.join(FOREIGN_KINDS)} (default: all)")
    bs.add_argument("--episodes", type=cli.bounded_int(1, 100_000, "the episode count"), default=50,
                    help="episodes per kind and speed")
    bs.add_argument("--seed", type=cli.seed, default=0)
    bs.add_argument("--out", type=cli.folder, required=True, help="folder for belt_sweep.{json,csv,md,png}")
    bs.add_argument("--overwrite", action="store_true", help="replace the sweep files already in --out")
    bs.add_argument("--workers", type=cli.bounded_int(1, 256, "the worker count"), default=1,
                    help="processes that run the (speed, kind) cells side by side")
    belt_reach(bs)
    bs.add_argument("--json", action="store_true", help="print only the JSON line")
    cv = sub.add_parser("conveyor", help="the cell on a running belt: a stream of objects, the camera, the dispatcher")
    cv.add_argument("policy", type=cli.file_path, help=policy_help + " of the conveyor preset")
    cv.add_argument("--belt-speed", type=cli.belt_speed, default=0.1, help="m/s (default 0.1)")
    cv.add_argument("--rate", type=cli.finite_float(0.01, 600.0, "--rate"), default=4.0,
                    help="foreign objects per minute, arriving at random (default 4)")
    cv.add_argument("--minutes", type=cli.finite_float(0.01, 24 * 60.0, "--minutes"), default=10.0,
                    help="simulated minutes of arrivals (default 10); the run then lets the last object pass")
    cv.add_argument("--mix", type=cli.mix_entry, nargs="+", default=None, metavar="KIND=WEIGHT",
                    help=f"the kinds that arrive and their weights, from {', '.join(FOREIGN_KINDS)} (default: all, even)")
    cv.add_argument("--seed", type=cli.seed, default=0)
    cv.add_argument("--noise", type=cli.noise, default=0.0, help="sigma of Gaussian noise on the policy's actions")
    cv.add_argument("--reach", choices=["policy", "oracle"], default="policy",
                    help="oracle: the reach's ceiling controller (the IK of the camera's points) instead of the policy")
    belt_reach(cv)
    cv.add_argument("--json", action="store_true", help="one JSON line per object, then the summary")
    cv.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (it shows with --json too)")
    cli.add_cell_options(cv)
    cv.add_argument("--plots", type=cli.folder, default=None, help="folder for the timeline and throughput PNGs")
    cv.add_argument("--video", type=cli.file_path, default=None,
                    help="MP4 of the overhead and side views, 4 times faster than the cell (needs EGL or OSMesa)")
    cv.add_argument("--overwrite", action="store_true", help="replace plots or a video already there")
    cs = sub.add_parser("conveyor-sweep", help="the conveyor's removal rate against the arrival rate")
    cs.add_argument("policy", type=cli.file_path, help=policy_help + " of the conveyor preset")
    cs.add_argument("--rates", type=cli.finite_float(0.01, 600.0, "--rates"), nargs="+", default=[2, 4, 6, 8, 12, 16, 20],
                    metavar="R", help="arrivals per minute, one run each (default 2 4 6 8 12 16 20)")
    cs.add_argument("--minutes", type=cli.finite_float(0.01, 24 * 60.0, "--minutes"), default=10.0)
    cs.add_argument("--belt-speed", type=cli.belt_speed, default=0.1)
    cs.add_argument("--seed", type=cli.seed, default=0)
    cs.add_argument("--workers", type=cli.bounded_int(1, 256, "the worker count"), default=1)
    cs.add_argument("--out", type=cli.folder, required=True, help="folder for conveyor_sweep.{json,md,png}")
    cs.add_argument("--overwrite", action="store_true", help="replace the sweep files already in --out")
    cli.add_cell_options(cs)
    belt_reach(cs)
    cs.add_argument("--json", action="store_true", help="print only the JSON line")
    rb = sub.add_parser("robustness", help="the paper's Table 3: success under action noise, both modes")
    rb.add_argument("policy", type=cli.file_path, help=policy_help)
    rb.add_argument("--episodes", type=cli.episodes, default=50)
    rb.add_argument("--seed", type=cli.seed, default=0)
    rb.add_argument("--noises", type=cli.noise, nargs="+", default=list(ROBUSTNESS_NOISES))
    rb.add_argument("--rule", choices=[*COMPLETION_RULES, "both"], default="hold")
    rb.add_argument("--no-ceiling", action="store_true", help="leave out the oracle's ceiling rows")
    disturbances(rb, action=False)
    rb.add_argument("--json", action="store_true", help="print only the JSON line")
    ex = sub.add_parser("experiments", help="train and test the comparison or the ablation over several seeds")
    ex.add_argument("--suite", choices=["compare", "ablation"], required=True)
    ex.add_argument("--seeds", type=cli.bounded_int(1, 100, "the seed count"), default=5)
    ex.add_argument("--out", type=cli.folder, required=True)
    ex.add_argument("--runs", type=cli.folder, default=None,
                    help="the run pool (default OUT/runs); give both suites one pool to share their common runs")
    ex.add_argument("--quick", action="store_true", help="tiny runs that only exercise the machinery")
    ex.add_argument("--total-env-steps", type=cli.bounded_int(1, cli.ENV_STEPS_MAX, "--total-env-steps"), default=None,
                    help="override the preset's env steps per run")
    ex.add_argument("--no-progress", action="store_true")
    x = sub.add_parser("export", help="write the self-describing numpy policy file (and ONNX)")
    x.add_argument("policy", type=cli.file_path, help=policy_help)
    x.add_argument("--out", type=cli.file_path, required=True)
    x.add_argument("--onnx", type=cli.file_path, default=None)
    x.add_argument("--overwrite", action="store_true", help="replace policy files already there")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from mjx_grasp.cli import error
    from mjx_grasp.signals import outcome, stop_on_signals

    stop_on_signals()
    try:
        return _evaluate(args)
    except KeyboardInterrupt as e:  # while starting up, before the command runs
        how, code = outcome(e)
        error(f"{how} before the command started")
        return code


def _evaluate(args: argparse.Namespace) -> int:
    if args.cmd in ("conveyor", "conveyor-sweep") or getattr(args, "video", None) is not None:
        import os

        # headless rendering (Mesa's EGL) unless the user chose a backend; mujoco reads this
        # once, when it is first imported, and the error types below import it
        os.environ.setdefault("MUJOCO_GL", "egl")
    from mjx_grasp.cli import CliError, error, print_json, use_compile_cache, write_error
    from mjx_grasp.signals import outcome, raise_if_pending

    use_compile_cache()
    from mjx_grasp.config import ConfigError
    from mjx_grasp.errors import TrainingError
    from mjx_grasp.export import ExportError
    from mjx_grasp.media import MediaError
    from mjx_grasp.rundir import RunDirError, removed_if_failed

    command = {"reach": reach, "robustness": robustness, "experiments": experiments,
               "pick-place": pick_place, "replay": pick_place,
               "belt": belt, "conveyor": conveyor, "conveyor-sweep": conveyor_sweep,
               "export": export}[args.cmd]
    try:
        raise_if_pending()  # a stop whose exception was lost while starting up
        with removed_if_failed():  # an output folder made for the command goes again if it fails before writing
            result = command(args)
        raise_if_pending()  # one that a library swallowed while the command ran
    except (CliError, ConfigError, ExportError, MediaError, RunDirError, TrainingError, ValueError) as e:
        return error(str(e))
    except OSError as e:
        return error(write_error(e))
    except KeyboardInterrupt as e:
        how, code = outcome(e)
        error(f"{how}: nothing half-written is left (outputs are written whole or not at all)")
        return code
    print_json(result)
    return 0


if __name__ == "__main__":
    from mjx_grasp.signals import exit_process

    exit_process(main())
